"""tricopter_common.params: Section V presets, Section V parameter errors and validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tricopter_common.params import (
    ActuatorLimits,
    GroundContact,
    ModelErrors,
    ParameterError,
    PlantConfig,
    VehicleParams,
    WindParams,
    load_plant_config,
    paper_model_errors,
    paper_plant,
    paper_vehicle,
    sitl_plant,
)

# --- Section V values ----------------------------------------------------------------------------


def test_paper_vehicle_section_v_values():
    vp = paper_vehicle()
    np.testing.assert_array_equal(vp.b_p, [[0.1940, -0.1120, 0.0], [0.0, 0.2240, 0.0], [-0.1940, -0.1120, 0.0]])
    assert vp.b_F == 3.409e-4
    assert vp.b_T == 7.444e-3
    assert vp.d == 0.014
    assert vp.m_b == 1.0
    assert vp.m_p == 0.060
    np.testing.assert_array_equal(vp.J, np.diag([0.0205, 0.0211, 0.0344]))
    np.testing.assert_allclose(vp.J_p, np.diag([0.1341e-4, 0.1341e-4, 0.0919e-4]), rtol=1e-15)
    assert vp.g == 9.81
    assert vp.rho == 1.225
    assert vp.m_total == pytest.approx(1.18, abs=1e-15)
    np.testing.assert_array_equal(vp.m_p_vec, [0.0, 0.0, 0.014])
    assert vp.spin_sign == 1
    assert paper_vehicle(spin_sign=-1).spin_sign == -1


def test_legs_are_120_degrees_apart_at_same_length():
    bp = paper_vehicle().b_p
    r = np.linalg.norm(bp, axis=1)
    np.testing.assert_allclose(r, 0.224, atol=2e-4)
    ang = np.degrees(np.arctan2(bp[:, 1], bp[:, 0]))
    np.testing.assert_allclose(np.sort(np.mod(ang, 360)), [90.0, 210.0, 330.0], atol=0.05)


def test_paper_model_errors_values():
    e = paper_model_errors()
    assert (e.b_F, e.b_T, e.d, e.m_b, e.m_p, e.J_p, e.J) == (0.033, 0.033, 0.01, 0.01, 0.33, 0.33, 0.0)


def test_with_errors_applies_section_v_errors():
    vp = paper_vehicle()
    m = vp.with_errors(paper_model_errors())
    assert m.b_F == pytest.approx(3.409e-4 * 1.033, rel=1e-14)
    assert m.b_T == pytest.approx(7.444e-3 * 1.033, rel=1e-14)
    assert m.d == pytest.approx(0.014 * 1.01, rel=1e-14)
    assert m.m_b == pytest.approx(1.01, rel=1e-14)
    assert m.m_p == pytest.approx(0.060 * 1.33, rel=1e-14)
    np.testing.assert_allclose(m.J_p, vp.J_p * 1.33, rtol=1e-14)
    # untouched
    np.testing.assert_array_equal(m.J, vp.J)
    np.testing.assert_array_equal(m.b_p, vp.b_p)
    assert (m.g, m.rho, m.spin_sign) == (vp.g, vp.rho, vp.spin_sign)
    # the truth is not modified (frozen)
    assert vp.m_p == 0.060


def test_with_errors_each_error_acts_on_its_own_field():
    vp = paper_vehicle()
    for name in ("b_F", "b_T", "d", "m_b", "m_p", "J_p", "J"):
        m = vp.with_errors(ModelErrors(**{name: 0.5}))
        for other in ("b_F", "b_T", "d", "m_b", "m_p", "J_p", "J"):
            a, b = np.asarray(getattr(m, other)), np.asarray(getattr(vp, other))
            if other == name:
                np.testing.assert_allclose(a, 1.5 * b, rtol=1e-14, err_msg=name)
            else:
                np.testing.assert_array_equal(a, b, err_msg=f"error on {name} changed {other}")


def test_paper_and_sitl_plant_presets():
    p = paper_plant()
    assert p.wind.kind == "fresh_breeze"
    assert p.wind.mean_speed_m_s == pytest.approx(19 * 1852 / 3600, abs=0.01)
    np.testing.assert_array_equal(p.wind.gust_bound_m_s, [1.0, 0.8, 0.5])
    np.testing.assert_array_equal(p.wind.cda_m2, [0.012, 0.012, 0.024])
    np.testing.assert_array_equal(p.wind.r_cp_b_m, [0.0, 0.0, 0.015])
    assert not p.limits.enabled and not p.contact.enabled and not p.noise.enabled
    assert p.step_s == 0.0005
    assert p.vehicle.spin_sign == 1
    assert paper_plant(wind=False).wind.kind == "calm"
    s = sitl_plant()
    assert s.limits.enabled and s.contact.enabled
    assert s.vehicle.spin_sign == -1
    assert s.wind.kind == "calm"


def test_presets_are_frozen_and_read_only():
    vp = paper_vehicle()
    with pytest.raises(dataclasses.FrozenInstanceError):
        vp.m_b = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        vp.J[0, 0] = 1.0


def test_plant_config_dict_round_trip():
    cfg = sitl_plant(wind=True, step_s=0.001)
    back = PlantConfig.from_dict(cfg.to_dict())
    assert back.to_dict() == cfg.to_dict()
    assert back.step_s == 0.001 and back.wind.kind == "fresh_breeze" and back.contact.enabled


# --- validation ----------------------------------------------------------------------------------


def _vehicle_kwargs(**over):
    d = paper_vehicle().to_dict()
    d.update(over)
    return d


@pytest.mark.parametrize("field", ["m_b", "m_p", "b_F", "b_T", "d", "g"])
@pytest.mark.parametrize("value", [-1.0, 0.0])
def test_non_positive_scalars_rejected(field, value):
    with pytest.raises(ParameterError, match=rf"VehicleParams\.{field}\b"):
        VehicleParams(**_vehicle_kwargs(**{field: value}))


def test_negative_rho_rejected_zero_allowed():
    with pytest.raises(ParameterError, match=r"VehicleParams\.rho"):
        VehicleParams(**_vehicle_kwargs(rho=-0.1))
    assert VehicleParams(**_vehicle_kwargs(rho=0.0)).rho == 0.0


def _nan_like(value):
    if isinstance(value, bool):
        return math.nan
    if isinstance(value, (int, float)):
        return math.nan
    a = np.array(value, dtype=float)
    a.flat[a.size // 2] = math.nan
    return a.tolist()


_NAN_CASES = []
_BASES = [(VehicleParams, paper_vehicle()), (ModelErrors, paper_model_errors())]
# every nested table of PlantConfig (limits, contact, noise, wind, and any added later)
for _f in dataclasses.fields(PlantConfig):
    _v = getattr(paper_plant(), _f.name)
    if dataclasses.is_dataclass(_v) and not isinstance(_v, VehicleParams):
        _BASES.append((type(_v), _v))
for _cls, _base in _BASES:
    for _f in dataclasses.fields(_cls):
        _v = getattr(_base, _f.name)
        if isinstance(_v, str):
            continue
        _NAN_CASES.append(pytest.param(_cls, _base, _f.name, id=f"{_cls.__name__}.{_f.name}"))


@pytest.mark.parametrize("cls, base, name", _NAN_CASES)
def test_nan_anywhere_rejected_naming_the_field(cls, base, name):
    data = base.to_dict()
    data[name] = _nan_like(data[name])
    with pytest.raises(ParameterError, match=rf"{cls.__name__}\.{name}\b"):
        cls(**data)


def test_nan_and_bad_step_in_plant_config():
    for bad in (math.nan, 0.0, -0.0005, math.inf, 0.02):
        with pytest.raises(ParameterError, match=r"PlantConfig\.step_s"):
            PlantConfig(vehicle=paper_vehicle(), step_s=bad)
    with pytest.raises(ParameterError, match=r"PlantConfig\.vehicle"):
        PlantConfig(vehicle=paper_vehicle().to_dict())  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["J", "J_p"])
def test_inertia_not_symmetric_rejected(name):
    J = np.array(getattr(paper_vehicle(), name)) + 0.0
    J[0, 1] += 1e-2 * J[0, 0]
    with pytest.raises(ParameterError, match=rf"VehicleParams\.{name}\b.*symmetric"):
        VehicleParams(**_vehicle_kwargs(**{name: J}))


@pytest.mark.parametrize("name", ["J", "J_p"])
@pytest.mark.parametrize("kind", ["negative", "singular", "indefinite"])
def test_inertia_not_positive_definite_rejected(name, kind):
    J = np.array(getattr(paper_vehicle(), name)) + 0.0
    s = J[0, 0]
    if kind == "negative":
        J[2, 2] = -s
    elif kind == "singular":
        J[1, 1] = 0.0
    else:  # symmetric with positive diagonal but a negative eigenvalue
        J[0, 1] = J[1, 0] = 2.0 * s
    with pytest.raises(ParameterError, match=rf"VehicleParams\.{name}\b.*positive definite"):
        VehicleParams(**_vehicle_kwargs(**{name: J}))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9), st.floats(1e-6, 10.0))
def test_inertia_validation_property(entries, shift):
    """Any symmetric matrix is accepted iff its smallest eigenvalue is positive."""
    B = np.array(entries).reshape(3, 3)
    S = B @ B.T
    lam_min = float(np.linalg.eigvalsh(S)[0])
    J_ok = S + shift * np.eye(3)  # lambda_min >= shift > 0
    assert np.array_equal(VehicleParams(**_vehicle_kwargs(J=J_ok)).J, J_ok)
    J_bad = S - (lam_min + shift) * np.eye(3)  # lambda_min = -shift < 0
    with pytest.raises(ParameterError, match=r"VehicleParams\.J\b"):
        VehicleParams(**_vehicle_kwargs(J=J_bad))


def test_wrong_shapes_and_types_rejected():
    with pytest.raises(ParameterError, match=r"VehicleParams\.b_p"):
        VehicleParams(**_vehicle_kwargs(b_p=[[0.1, 0.0, 0.0]]))
    with pytest.raises(ParameterError, match=r"VehicleParams\.J\b"):
        VehicleParams(**_vehicle_kwargs(J=[1.0, 2.0, 3.0]))
    with pytest.raises(ParameterError, match=r"VehicleParams\.m_b"):
        VehicleParams(**_vehicle_kwargs(m_b="1.0"))
    with pytest.raises(ParameterError, match=r"VehicleParams\.spin_sign"):
        VehicleParams(**_vehicle_kwargs(spin_sign=0))
    with pytest.raises(ParameterError, match=r"ActuatorLimits\.enabled"):
        ActuatorLimits(enabled=1)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"WindParams\.kind"):
        WindParams(kind="gale")
    with pytest.raises(ParameterError, match=r"WindParams\.freq_max_rad_s"):
        WindParams(freq_min_rad_s=5.0, freq_max_rad_s=1.0)
    with pytest.raises(ParameterError, match=r"GroundContact\.feet_b"):
        GroundContact(feet_b=[[0.0, 0.0]])
    with pytest.raises(ParameterError, match=r"ModelErrors\.m_p"):
        ModelErrors(m_p=-1.5)


def test_unknown_key_in_from_dict_rejected():
    with pytest.raises(ParameterError, match=r"VehicleParams.*m_bb"):
        VehicleParams.from_dict(_vehicle_kwargs(m_bb=1.0))
    data = paper_plant().to_dict()
    data["limits"]["gimbal_torque"] = 1.0
    with pytest.raises(ParameterError, match=r"PlantConfig\.limits.*gimbal_torque"):
        PlantConfig.from_dict(data)
    with pytest.raises(ParameterError, match=r"PlantConfig.*stepsize"):
        PlantConfig.from_dict({**paper_plant().to_dict(), "stepsize": 0.001})


def test_nested_bad_value_from_dict_names_field():
    data = paper_plant().to_dict()
    data["vehicle"]["m_p"] = -0.06
    with pytest.raises(ParameterError, match=r"VehicleParams\.m_p"):
        PlantConfig.from_dict(data)


# --- TOML ----------------------------------------------------------------------------------------

GOOD_TOML = """
step_s = 0.00025

[vehicle]
m_b = 1.2
rho = 0.0

[limits]
enabled = true
gimbal_torque_max_nm = 0.3

[contact]
enabled = true
ground_z_m = -1.0

[wind]
kind = "calm"
"""


def test_load_plant_config_good_file(tmp_path):
    f = tmp_path / "plant.toml"
    f.write_text(GOOD_TOML)
    cfg = load_plant_config(f)
    assert cfg.step_s == 0.00025
    assert cfg.vehicle.m_b == 1.2 and cfg.vehicle.rho == 0.0
    assert cfg.vehicle.b_F == paper_vehicle().b_F  # missing vehicle keys come from the paper preset
    assert cfg.limits.enabled and cfg.limits.gimbal_torque_max_nm == 0.3
    assert cfg.contact.enabled and cfg.contact.ground_z_m == -1.0
    assert cfg.wind.kind == "calm"
    assert not cfg.noise.enabled


def test_load_plant_config_empty_file_is_paper_vehicle(tmp_path):
    f = tmp_path / "empty.toml"
    f.write_text("")
    cfg = load_plant_config(str(f))
    assert cfg.vehicle.to_dict() == paper_vehicle().to_dict()


@pytest.mark.parametrize("text, field", [
    ("[vehicle]\nm_b = -1.0\n", r"VehicleParams\.m_b"),
    ("[vehicle]\nJ = [[0.02, 0.001, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.03]]\n", r"VehicleParams\.J\b"),
    ("[vehicle]\nJ_p = [[1e-5, 0.0, 0.0], [0.0, -1e-5, 0.0], [0.0, 0.0, 1e-5]]\n", r"VehicleParams\.J_p"),
    ("[vehicle]\nmass = 1.0\n", r"mass"),
    ("step_s = 0.0\n", r"PlantConfig\.step_s"),
    ("step_s = nan\n", r"PlantConfig\.step_s"),
    ("[wind]\nkind = \"fresh_breeze\"\ngust_bound_m_s = [1.0, -0.8, 0.5]\n", r"WindParams\.gust_bound_m_s"),
    ("[wind]\nseed = 1.5\n", r"WindParams\.seed"),
    ("[contact]\nfriction_mu = -0.1\n", r"GroundContact\.friction_mu"),
    ("[noise]\npos_std_m = -1.0\n", r"SensorNoise\.pos_std_m"),
    ("[limits]\nrotor_speed_max_rad_s = 0\n", r"ActuatorLimits\.rotor_speed_max_rad_s"),
    ("[limits]\nenabeld = true\n", r"enabeld"),
])
def test_load_plant_config_bad_field(tmp_path, text, field):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ParameterError, match=field):
        load_plant_config(f)


# --- known bugs (these tests fail until the source is fixed) ---------------------------------------


@pytest.mark.parametrize("text", [
    '[contact]\nfeet_b = "abc"\n',
    "[contact]\nfeet_b = [[0.1, 0.0, -0.15], [0.0, 0.1]]\n",  # ragged
], ids=["non-numeric", "ragged"])
def test_bad_feet_b_in_toml_raises_parameter_error(tmp_path, text):
    """BUG (params.py, GroundContact.__post_init__, `np.array(self.feet_b, dtype=float)`): a
    non-numeric or ragged feet_b escapes as a bare numpy ValueError that does not name the field."""
    f = tmp_path / "bad.toml"
    f.write_text(text)
    try:
        load_plant_config(f)
    except ParameterError as exc:
        assert "GroundContact.feet_b" in str(exc)
    except Exception as exc:  # noqa: BLE001
        pytest.fail(f"BUG: bad feet_b raised {type(exc).__name__}({exc}) instead of a ParameterError "
                    "naming GroundContact.feet_b")
    else:
        pytest.fail("bad feet_b was accepted")


def test_missing_field_in_from_dict_raises_parameter_error():
    """BUG (params.py, _Validated.from_dict, `return cls(**kwargs)`): ParameterError's contract is
    'a parameter is missing, of the wrong shape, ...', but a missing required field raises a
    TypeError from the dataclass __init__."""
    data = paper_vehicle().to_dict()
    del data["b_F"]
    try:
        VehicleParams.from_dict(data)
    except ParameterError as exc:
        assert "b_F" in str(exc)
    except Exception as exc:  # noqa: BLE001
        pytest.fail(f"BUG: a missing field raised {type(exc).__name__}({exc}) instead of a ParameterError "
                    "naming VehicleParams.b_F")
    else:
        pytest.fail("a missing required field was accepted")
