"""Tests of ``HuntConfig`` validation, derived values and scenario parsing."""

from __future__ import annotations

import math
import warnings

import pytest

from usvhunt_sb3.config import HuntConfig, parse_scenario, refuse_owned_overrides


def test_defaults_are_valid_and_match_the_spec():
    cfg = HuntConfig()
    assert (cfg.n_usvs, cfg.n_evaders) == (12, 6)
    assert cfg.d_cap == 150.0 and cfg.alpha_cap == math.pi
    assert cfg.n_steps == 400
    assert cfg.scenario == "12v6"


@pytest.mark.parametrize(
    ("alpha_cap", "n_req"), [(math.pi, 3), (2 * math.pi, 2), (math.pi / 2, 5), (2 * math.pi / 3, 4)]
)
def test_n_required(alpha_cap, n_req):
    assert HuntConfig(alpha_cap=alpha_cap).n_required == n_req


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("n_usvs", 0),
        ("n_usvs", -3),
        ("n_usvs", 2.5),
        ("n_usvs", True),
        ("n_evaders", 0),
        ("substeps", 0),
        ("d_cap", -1.0),
        ("d_cap", 0.0),
        ("d_comm", -800.0),
        ("d_obs", -1.0),
        ("d_threat", -1.0),
        ("d_collision", -0.5),
        ("alpha_cap", 0.0),
        ("alpha_cap", -1.0),
        ("alpha_cap", 2 * math.pi + 1e-3),
        ("difficulty", -0.01),
        ("difficulty", 1.01),
        ("dt", 0.0),
        ("t_max", float("nan")),
        ("usv_v_max", float("inf")),
        ("evader_v_max", -5.0),
        ("spawn_inner", 1.0),
        ("max_failures", -1),
        ("reward_weights", (1.0, 1.0, 1.0)),
        ("evader_speed_range", (0.4, 1.0, 2.0)),
        ("d_cap_range", (0.0, 1.0)),
        ("evader_strategy", ""),
        ("r_cap", "big"),
    ],
)
def test_bad_values_are_rejected_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        HuntConfig(**{field: value})


def test_max_failures_cannot_exceed_n_usvs():
    HuntConfig(n_usvs=3, max_failures=3)
    with pytest.raises(ValueError, match="max_failures"):
        HuntConfig(n_usvs=3, max_failures=4)


def test_alpha_cap_two_pi_is_allowed():
    assert HuntConfig(alpha_cap=2 * math.pi).alpha_cap == 2 * math.pi


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown HuntConfig field.*n_usv"):
        HuntConfig.from_dict({"n_usv": 4})
    with pytest.raises(ValueError, match="unknown"):
        HuntConfig.from_dict({"_extra": {}})


def test_to_dict_round_trip_and_replace_validates():
    cfg = HuntConfig(n_usvs=7, n_evaders=4, reward_weights=(1, 2, 3, 4))
    again = HuntConfig.from_dict(cfg.to_dict())
    assert again == cfg
    assert again.reward_weights == (1.0, 2.0, 3.0, 4.0)
    assert cfg.replace(d_cap=100.0).d_cap == 100.0
    with pytest.raises(ValueError, match="d_cap"):
        cfg.replace(d_cap=-1.0)


@pytest.mark.parametrize(("name", "expected"), [("12v6", (12, 6)), ("usv_hunt-3v1", (3, 1)), (" 48v24 ", (48, 24))])
def test_parse_scenario(name, expected):
    assert parse_scenario(name) == expected


@pytest.mark.parametrize("name", ["", "12x6", "v6", "12v", "-1v2", "12v6v", "usv_hunt12v6", "twelve v six", "1.5v2"])
def test_parse_scenario_rejects_bad_names(name):
    with pytest.raises(ValueError, match="scenario"):
        parse_scenario(name)


def test_from_scenario():
    cfg = HuntConfig.from_scenario("usv_hunt-7v4", t_max=30.0)
    assert (cfg.n_usvs, cfg.n_evaders, cfg.t_max) == (7, 4, 30.0)
    with pytest.raises(ValueError, match="scenario"):
        HuntConfig.from_scenario("7by4")
    with pytest.raises(ValueError, match="n_usvs"):
        HuntConfig.from_scenario("0v4")
    with pytest.raises(ValueError, match="unknown"):
        HuntConfig.from_scenario("7v4", bogus=1)


def test_curriculum_endpoints():
    cfg = HuntConfig()
    assert cfg.effective_evader_v_max(0.0) == pytest.approx(0.4 * 5.0)
    assert cfg.effective_evader_v_max(1.0) == pytest.approx(5.0)
    assert cfg.effective_d_cap(0.0) == pytest.approx(2 * 150.0)
    assert cfg.effective_d_cap(1.0) == pytest.approx(150.0)
    assert cfg.effective_d_cap(0.5) == pytest.approx(225.0)
    assert HuntConfig(difficulty=0.0).effective_d_cap() == pytest.approx(300.0)


def test_refuse_owned_overrides_names_the_key_and_its_owner():
    owners = {"n_usvs": "--scenarios", "max_failures": "--failures"}
    refuse_owned_overrides({"t_max": 30.0}, owners)  # keys nobody else owns pass
    with pytest.raises(ValueError, match="^--env-kwargs max_failures: set it with --failures$"):
        refuse_owned_overrides({"n_usvs": 4, "max_failures": 2}, owners, label="--env-kwargs")  # first by name


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("reward_weights", 1),
        ("reward_weights", [1, 1, "x", 1]),
        ("reward_weights", "1111"),
        ("evader_speed_range", 0.5),
        ("d_cap_range", [2.0, None]),
    ],
)
def test_list_fields_of_the_wrong_type_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"^{field} must be a"):
        HuntConfig(**{field: value})


def test_failure_interval_is_a_whole_number_of_steps():
    with pytest.raises(ValueError, match=r"failure_interval=2.5 must be a whole number of steps, a multiple of dt=1.0"):
        HuntConfig(failure_interval=2.5, max_failures=1)
    assert HuntConfig(failure_interval=2.5, dt=0.5).failure_interval == 2.5
    assert HuntConfig(dt=2.0).dt == 2.0  # no USV fails: the default 15 s interval is not checked
    with pytest.raises(ValueError, match="failure_interval=15.0 must be a whole number of steps"):
        HuntConfig(dt=2.0, max_failures=1)
    assert HuntConfig(failure_interval=0.3, dt=0.1).failure_interval == 0.3  # float division: 2.9999...


@pytest.mark.parametrize(
    "kwargs", [{"dt": 6.0}, {"dt": 2.0, "substeps": 1}, {"dt": 1.0, "substeps": 1}, {"dt": 4.0}, {"k_omega": 9.0}]
)
def test_a_sub_step_the_controller_cannot_settle_at_is_refused(kwargs):
    # dt/substeps >= 1 s with the default gains (or h k_omega >= 2): the heading loop's step has an
    # eigenvalue on or outside the unit circle, and the boats wobble about a held heading.
    with pytest.raises(ValueError, match=r"sub-step dt/substeps = .* raise substeps to at least"):
        HuntConfig(**kwargs)


@pytest.mark.parametrize("kwargs", [{"dt": 0.5}, {"dt": 3.0}, {"dt": 3.9}, {"dt": 6.0, "substeps": 7}])
def test_sub_steps_below_the_limit_are_accepted(kwargs):
    HuntConfig(**kwargs)


def test_numpy_scalars_become_python_numbers_and_infinite_bounds_are_open():
    import numpy as np

    cfg = HuntConfig(n_usvs=np.int64(4), n_evaders=np.int32(2), d_obs=np.float32(400.0), evader_memory=np.bool_(True))
    assert (type(cfg.n_usvs), type(cfg.d_obs), type(cfg.evader_memory)) == (int, float, bool)
    assert HuntConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match=r"d_obs=inf is out of range: allowed \(0, inf\)"):
        HuntConfig(d_obs=math.inf)
    with pytest.raises(ValueError, match=r"allowed \(-inf, inf\)"):
        HuntConfig(reward_weights=(1.0, 1.0, 1.0, math.inf))


def test_a_world_too_small_to_encircle_is_warned_about():
    with pytest.warns(UserWarning, match=r"n_usvs=2 < n_required=3 .* no evader can be captured"):
        HuntConfig(n_usvs=2, n_evaders=1)
    with pytest.warns(UserWarning, match=r"n_usvs=12 < n_required=13"):
        HuntConfig(alpha_cap=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        HuntConfig(n_usvs=3, n_evaders=1)


def test_an_undamped_heading_loop_is_refused():
    # k_omega = 0: the step matrix has determinant 1, and the heading wobbles about its target for good.
    with pytest.raises(ValueError, match=r"k_omega=0.0 is out of range: allowed \(0, inf\)"):
        HuntConfig(k_omega=0.0)
