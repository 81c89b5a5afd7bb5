# Source on a lent card after `bash .whl-b/install.sh` (benchmarks/gpu_prepare.sh prepared the carried folders):
# gitpython from .whl-c into /tmp/site beside warp, newton and rsl-rl, and the carried hallway stages, copied to
# /tmp/stages so that later calls on the warm machine find them without carrying them again.
if [ -d .whl-c ] && ! [ -d /tmp/site/git ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whl-c/*.whl
fi
if [ -d .stages ]; then mkdir -p /tmp/stages && cp -r .stages/. /tmp/stages/; fi
export PYTHONPATH=/tmp/site GIT_PYTHON_REFRESH=quiet WARPCROWD_CACHE=/tmp/stages
