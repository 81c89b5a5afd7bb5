# Sourced by the gpu_*.sh scripts. Warp prints one line per kernel module it loads
# ("Module kernels.crowd 1a2b3c4 load on device 'cuda:0' took 2.10 ms  (cached)"): drop those and only those, since
# "ModuleNotFoundError: No module named 'git'" is often the one line that says why a run stopped.
drop_module_loads() { grep -Ev "^Module [^ ]+ [^ ]+ load on device" || true; }
