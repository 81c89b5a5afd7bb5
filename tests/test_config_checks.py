"""Bad config values and --set overrides fail with a ConfigError naming the field (no simulation: fast)."""

import warnings

import pytest

from warpcrowd.cli import apply_overrides
from warpcrowd.config import (ConfigError, ContactConfig, CrowdConfig, PhysicsConfig, SceneConfig, TrainConfig,
                              WarpCrowdConfig)

BOOL_FIELDS = ["crowd.bidirectional", "physics.nan_guard", "physics.cuda_graph", "physics.park_kinematic",
               "train.mixed_precision", "contact.region_thresholds"]


def override(*items):
    cfg = WarpCrowdConfig(num_envs=2, device="cpu")
    apply_overrides(cfg, list(items))
    return cfg


@pytest.mark.parametrize("key", BOOL_FIELDS)
@pytest.mark.parametrize("text", ["False", "True", "0", "1", '"yes"', "null", "[true]"])
def test_bool_fields_refuse_anything_but_true_or_false(key, text):
    with pytest.raises(ConfigError, match=rf"{key} must be true or false"):
        override(f"{key}={text}")


@pytest.mark.parametrize("key", BOOL_FIELDS)
def test_bool_fields_take_json_true_and_false(key):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cfg = override(f"{key}=false", f"{key}=true")
        section, name = key.split(".")
        assert getattr(getattr(cfg, section), name) is True
        cfg = override(f"{key}=false")
        assert getattr(getattr(cfg, section), name) is False


def test_bool_fields_checked_at_construction():
    for make, name in ((lambda: CrowdConfig(bidirectional=1), "crowd.bidirectional"),
                       (lambda: PhysicsConfig(nan_guard="False"), "physics.nan_guard"),
                       (lambda: PhysicsConfig(cuda_graph=0), "physics.cuda_graph"),
                       (lambda: PhysicsConfig(park_kinematic=None), "physics.park_kinematic"),
                       (lambda: TrainConfig(mixed_precision="true"), "train.mixed_precision"),
                       (lambda: ContactConfig(region_thresholds=1), "contact.region_thresholds")):
        with pytest.raises(ConfigError, match=name):
            make()


def test_python_spelling_of_a_bool_gets_a_hint():
    with pytest.raises(ConfigError, match="lower case"):
        override("crowd.bidirectional=False")


def test_nan_guard_off_warns():
    with pytest.warns(UserWarning, match="NaN.*not be detected"):
        override("physics.nan_guard=false")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        override("physics.nan_guard=true")          # on (the default): no warning


@pytest.mark.parametrize("section", ["crowd", "physics", "scene", "train", "shield"])
@pytest.mark.parametrize("text", ["5", '"x"', "null", "{}"])
def test_a_whole_section_cannot_be_replaced_by_a_value(section, text):
    with pytest.raises(ConfigError, match=rf"{section} is a config section.*set its fields, e\.g\. {section}\."):
        override(f"{section}={text}")


def test_validate_refuses_a_section_that_is_not_a_config():
    cfg = WarpCrowdConfig(num_envs=2, device="cpu")
    cfg.crowd = 5
    with pytest.raises(ConfigError, match=r"crowd is a config section.*crowd\."):
        cfg.validate()
    with pytest.raises(ConfigError, match="physics is a config section"):
        WarpCrowdConfig(num_envs=2, device="cpu", physics=CrowdConfig())


def test_a_value_is_not_a_section():
    with pytest.raises(ConfigError, match="unknown config section 'seed'"):
        override("seed.x=1")
    with pytest.raises(ConfigError, match="unknown config section 'validate'"):
        override("validate.x=1")


@pytest.mark.parametrize("item, field, what", [
    ("crowd.density_range_ppm2=1.0", "crowd.density_range_ppm2", r"\(low, high\)"),
    ("crowd.density_range_ppm2=[1.0]", "crowd.density_range_ppm2", r"\(low, high\)"),
    ("crowd.density_range_ppm2=\"0.5:1\"", "crowd.density_range_ppm2", r"\(low, high\)"),
    ("crowd.traffic_side=[1]", "crowd.traffic_side", "must be a string"),
    ("crowd.traffic_side=1", "crowd.traffic_side", "must be a string"),
    ("scene.stage_paths=/x.usda", "scene.stage_paths", "must be a list"),
    ("scene.stage_paths=[1]", r"scene.stage_paths\[0\]", "must be a string"),
    ("camera.extra_cameras=rear", "camera.extra_cameras", "must be a list"),
    ("camera.extra_cameras=[5]", "camera.extra_cameras", "unknown"),
    ("scene.stage_dir=5", "scene.stage_dir", "must be a string"),
    ("scene.stage_dir=[\"a\"]", "scene.stage_dir", "must be a string"),
    ("task.density_levels_ppm2=1", "task.density_levels_ppm2", "must be a list"),
    ("task.density_levels_ppm2=[\"a\"]", r"task.density_levels_ppm2\[0\]", "must be a number"),
])
def test_wrong_types_name_the_field_and_the_type(item, field, what):
    with pytest.raises(ConfigError, match=rf"{field}.*{what}"):
        override(item)


def test_a_string_where_a_list_is_wanted_shows_the_json_list():
    with pytest.raises(ConfigError, match=r'camera.extra_cameras=\["rear"\]'):
        override("camera.extra_cameras=rear")


def test_right_types_still_pass():
    cfg = override("crowd.density_range_ppm2=[0.5, 1.6]", "crowd.traffic_side=left", 'scene.stage_paths=["/x.usda"]',
                   'camera.extra_cameras=["rear", "down"]', "scene.stage_dir=/tmp/stages", "scene.stage_dir=null",
                   "task.density_levels_ppm2=[0, 0.2, 1.6]")
    assert cfg.crowd.density_range_ppm2 == (0.5, 1.6)
    assert cfg.scene.stage_paths == ["/x.usda"] and cfg.scene.stage_dir is None
    assert cfg.camera.extra_cameras == ["rear", "down"]
    SceneConfig(stage_dir="/tmp/s", stage_paths=("/a.usda",))


@pytest.mark.parametrize("item, field", [("seed=" + "9" * 400, "seed"), ("num_envs=" + "9" * 400, "num_envs"),
                                         ("crowd.density_ppm2=" + "9" * 400, "crowd.density_ppm2"),
                                         ("train.hidden_dims=[" + "9" * 400 + "]", r"train.hidden_dims\[0\]")])
def test_huge_integers_are_out_of_range_not_an_overflow(item, field):
    with pytest.raises(ConfigError, match=rf"{field}=.* is out of range"):
        override(item)


def test_huge_integer_message_stays_short():
    with pytest.raises(ConfigError) as e:
        override("seed=" + "9" * 400)
    assert len(str(e.value)) < 200
