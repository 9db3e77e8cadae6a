"""tricopter_common.params: Section V presets, Section V parameter errors and validation; the common
checks, and the autopilot's parameter store (autopilot.params), which validates through them."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.params import BY_NAME, SPECS, ParamSpec, ParamStore, cross_check
from tricopter_common.params import (
    ActuatorLimits,
    GroundContact,
    ModelErrors,
    ParameterError,
    PlantConfig,
    VehicleParams,
    WindParams,
    check_array,
    check_int,
    check_number,
    fmt_range,
    fmt_value,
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
    except Exception as exc:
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
    except Exception as exc:
        pytest.fail(f"BUG: a missing field raised {type(exc).__name__}({exc}) instead of a ParameterError "
                    "naming VehicleParams.b_F")
    else:
        pytest.fail("a missing required field was accepted")


# --- the common checks ---------------------------------------------------------------------------

NAME = "Thing.value"
finite = st.floats(allow_nan=False, allow_infinity=False)
non_finite = st.sampled_from([math.nan, math.inf, -math.inf])
not_numbers = st.one_of(st.booleans(), st.text(max_size=8), st.none(), st.lists(finite, max_size=3),
                        st.dictionaries(st.text(max_size=3), finite, max_size=2))


def _same(a: float, b: float) -> bool:
    """Equal including the sign of zero: "unchanged" means bit for bit."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@st.composite
def ranges(draw):
    lo, hi = sorted((draw(st.floats(-1e300, 1e300)), draw(st.floats(-1e300, 1e300))))
    return lo, hi


@settings(max_examples=300, deadline=None)
@given(ranges(), st.data())
def test_any_finite_value_in_range_is_accepted_unchanged(rng, data):
    lo, hi = rng
    v = data.draw(st.floats(min_value=lo, max_value=hi))
    out = check_number(NAME, v, lo=lo, hi=hi)
    assert type(out) is float and _same(out, v)
    assert _same(check_number(NAME, v), v)  # unbounded: any finite number
    if lo < v < hi:  # open ends refuse only the ends
        assert _same(check_number(NAME, v, lo=lo, hi=hi, lo_open=True, hi_open=True), v)


@settings(max_examples=300, deadline=None)
@given(ranges(), st.data())
def test_anything_out_of_range_or_non_finite_is_refused_naming_it(rng, data):
    lo, hi = rng
    # nextafter, not exclude_max: that lets -0.0 through for a bound of 0.0, which it equals
    v = data.draw(st.one_of(st.floats(max_value=math.nextafter(lo, -math.inf)),
                            st.floats(min_value=math.nextafter(hi, math.inf)), non_finite))
    with pytest.raises(ParameterError) as e:
        check_number(NAME, v, lo=lo, hi=hi, unit="m")
    text = str(e.value)
    assert text.startswith(f"{NAME}: {fmt_value(v)} ") and fmt_range(lo, hi, unit="m") in text, text
    assert float(fmt_value(v)) == v or math.isnan(v)  # the value shown is the value refused
    if math.isfinite(v):
        assert "outside" in text
    # the bounds themselves, when open
    for end in (lo, hi):
        with pytest.raises(ParameterError, match="outside"):
            check_number(NAME, end, lo=lo, hi=hi, lo_open=end == lo, hi_open=end == hi)


@settings(max_examples=200, deadline=None)
@given(st.one_of(non_finite, not_numbers), st.one_of(st.none(), finite))
def test_non_finite_and_non_numbers_are_refused_whatever_the_range(v, lo):
    with pytest.raises(ParameterError, match=rf"(?s)^{NAME}: .* is not (finite|a number)"):
        check_number(NAME, v, lo=lo)


@settings(max_examples=200, deadline=None)
@given(st.integers(-2**53, 2**53), st.integers(-2**53, 2**53), st.data())
def test_integers_in_range_are_accepted_and_fractions_refused(a, b, data):
    lo, hi = sorted((a, b))
    n = data.draw(st.integers(lo, hi))
    assert check_number(NAME, n, lo=lo, hi=hi, integer=True) == n
    assert check_number(NAME, float(n), lo=lo, hi=hi, integer=True) == n  # MAVLink's 1.0 is an integer
    assert check_int(NAME, n, lo=lo, hi=hi) == n
    if lo < hi and abs(n) < 2**40:
        f = n + 0.5 if n < hi else n - 0.5
        with pytest.raises(ParameterError, match="is not an integer"):
            check_number(NAME, f, lo=lo, hi=hi, integer=True)
        with pytest.raises(ParameterError, match="is not an int"):
            check_int(NAME, f, lo=lo, hi=hi)
    for out in (lo - 1, hi + 1):
        with pytest.raises(ParameterError, match="outside"):
            check_int(NAME, out, lo=lo, hi=hi)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(min_value=0.0, allow_infinity=False), min_size=3, max_size=3), st.integers(0, 2),
       st.one_of(st.floats(max_value=-5e-324), non_finite))
def test_arrays_are_checked_elementwise(elems, i, bad):
    a = check_array(NAME, elems, (3,), lo=0.0)
    assert a.tolist() == elems and not a.flags.writeable
    elems[i] = bad
    with pytest.raises(ParameterError, match=rf"^{NAME}: .*(outside \[0, inf\)|non-finite)"):
        check_array(NAME, elems, (3,), lo=0.0)


def test_a_huge_integer_is_out_of_range_not_an_overflow():
    with pytest.raises(ParameterError, match="outside"):
        check_number(NAME, 10**400, hi=1.0)


# --- the autopilot's parameter store -------------------------------------------------------------


def _valid(spec: ParamSpec, value) -> bool:
    """The oracle: what the store must accept, written independently of the checks."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        v = float(value)
    except OverflowError:
        return False
    return (math.isfinite(v) and spec.lo <= v <= spec.hi and (not spec.integer or v == int(v))
            and (spec.choices is None or int(v) in spec.choices))


def _parses(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _file_state(path: Path) -> bytes | None:
    return path.read_bytes() if path.exists() else None


@st.composite
def spec_and_value(draw):
    spec = draw(st.sampled_from(SPECS))
    value = draw(st.one_of(st.floats(spec.lo, spec.hi), st.floats(),
                           st.integers(int(spec.lo) - 2, int(spec.hi) + 2), st.integers(-10**30, 10**30),
                           not_numbers))
    return spec, value


@settings(max_examples=150, deadline=None)
@given(spec_and_value(), st.booleans())
def test_param_store_set_accepts_exactly_the_valid_values_and_a_refused_set_changes_nothing(sv, as_text):
    spec, value = sv
    if as_text and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = repr(value)  # what --param NAME=VALUE gives: parsed, then checked the same way
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "params.json"
        store = ParamStore(path)
        store.set("POS_KV", 30.0)  # a file with something in it
        before, version, on_disk = dict(store.values), store.version, _file_state(path)
        expect = _parses(value) and _valid(spec, float(value)) if isinstance(value, str) else _valid(spec, value)
        if expect:  # and it agrees with the others (the box fence's MIN below its MAX)
            expect = cross_check({**before, spec.name: float(value)}, (spec.name,)) == ""
        try:
            out = store.set(spec.name, value)
        except ParameterError as exc:
            assert not expect, f"{value!r} refused: {exc}"
            assert str(exc).startswith(f"{spec.name}: "), exc
            assert store.values == before and store.version == version and _file_state(path) == on_disk
        else:
            assert expect, f"{value!r} accepted for {spec}"
            assert _same(out, float(value)) and store[spec.name] == out and store.version == version + 1
            assert {k: v for k, v in store.values.items() if k != spec.name} == \
                {k: v for k, v in before.items() if k != spec.name}
            assert ParamStore(path).values == store.values  # persisted
        assert sorted(os.listdir(d)) == ["params.json"]  # no temporary file left behind


@settings(max_examples=100, deadline=None)
@given(st.text(min_size=1, max_size=20).filter(lambda n: n not in BY_NAME), finite)
def test_an_unknown_name_is_refused_and_changes_nothing(name, value):
    store = ParamStore(None)
    before = dict(store.values)
    with pytest.raises(ParameterError, match="unknown parameter"):
        store.set(name, value)
    with pytest.raises(ParameterError, match="unknown parameter"):
        store.get(name)
    assert store.values == before and store.version == 0


def test_refusal_texts_name_the_parameter_the_value_and_the_range():
    store = ParamStore(None)
    cases = [("POS_KX", 1e9, "POS_KX: 1e+09 outside [0.1, 1000] 1/s^2"),
             ("POS_KX", 1000.0000001, "POS_KX: 1000.0000001 outside [0.1, 1000] 1/s^2"),
             ("POS_KX", math.nan, "POS_KX: nan is not finite, range [0.1, 1000] 1/s^2"),
             ("POS_KX", "abc", "POS_KX: 'abc' is not a number, range [0.1, 1000] 1/s^2"),
             ("POS_KX", True, "POS_KX: True is not a number, range [0.1, 1000] 1/s^2"),
             ("COM_OBL_RC_ACT", 1.5, "COM_OBL_RC_ACT: 1.5 is not an integer, range [0, 7]"),
             ("COM_OBL_RC_ACT", 8, "COM_OBL_RC_ACT: 8 outside [0, 7]"),
             ("COM_OBL_RC_ACT", 2, "COM_OBL_RC_ACT: 2 is not one of 0, 1, 3, 4, 5, 7 on this vehicle"),
             # as text (--param NAME=VALUE, a file): the same choices, else a file the next start refuses
             ("COM_OBL_RC_ACT", "2", "COM_OBL_RC_ACT: 2 is not one of 0, 1, 3, 4, 5, 7 on this vehicle"),
             ("NAV_RCL_ACT", "4", "NAV_RCL_ACT: 4 is not one of 1, 2, 3, 6 on this vehicle"),
             ("POS_KXX", 1.0, "unknown parameter 'POS_KXX' (did you mean POS_KX")]
    for name, value, text in cases:
        with pytest.raises(ParameterError) as e:
            store.set(name, value)
        assert str(e.value).startswith(text), (str(e.value), text)
    assert store.set("COM_OBL_RC_ACT", 4.0) == 4.0 and store.set("POS_KX", " 90 ") == 90.0


def test_a_bad_spec_fails_at_definition():
    with pytest.raises(ParameterError, match="X: 5 outside"):
        ParamSpec("X", 5.0, 0.0, 1.0, "-", "default out of its own range")
    with pytest.raises(ParameterError, match="1 to 16 characters"):
        ParamSpec("A_NAME_TOO_LONG_X", 0.0, 0.0, 1.0, "-", "17 characters")
    with pytest.raises(ParameterError, match=r"X\.hi"):
        ParamSpec("X", 0.0, 1.0, 0.0, "-", "empty range")


def test_a_set_that_cannot_be_saved_is_refused_and_changes_nothing(tmp_path, monkeypatch):
    path = tmp_path / "params.json"
    store = ParamStore(path)
    store.set("POS_KX", 90.0)
    on_disk = path.read_bytes()

    def full(_fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(ParameterError, match=rf"POS_KX: not saved to {path} .*No space left.*stays 90"):
        store.set("POS_KX", 80.0)
    assert store["POS_KX"] == 90.0 and store.version == 1 and path.read_bytes() == on_disk
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.json"]


def test_a_missing_file_is_an_empty_one(tmp_path):
    store = ParamStore(tmp_path / "new" / "params.json")  # the launcher's --params-dir need not exist yet
    assert store.values == {s.name: float(s.default) for s in SPECS}
    store.set("POS_KX", 90.0)
    assert ParamStore(tmp_path / "new" / "params.json")["POS_KX"] == 90.0


BAD_FILES = {
    "not JSON": (b'{"POS_KX": 90,', "not valid JSON"),
    "empty": (b"", "not valid JSON"),
    "not UTF-8": (b'{"POS_KX": \xff}', "unreadable"),
    "a list": (b"[90]", "expected a JSON object"),
    "a duplicate": (b'{"POS_KX": 90, "POS_KX": 80}', "'POS_KX' appears twice"),
    "an unknown name": (b'{"POS_KX": 90, "POS_KXX": 80}', "unknown parameter 'POS_KXX'"),
    "out of range": (b'{"POS_KX": 1e9}', "POS_KX: 1e+09 outside [0.1, 1000]"),
    "NaN": (b'{"POS_KX": NaN}', "POS_KX: nan is not finite"),
    "a string": (b'{"POS_KX": "90"}', "POS_KX: '90' is not a number"),
    "a bool": (b'{"COM_DL_ACT": true}', "COM_DL_ACT: True is not a number"),
    "a fraction": (b'{"COM_DL_ACT": 0.5}', "COM_DL_ACT: 0.5 is not an integer"),
    "deep nesting": (b"[" * 100_000 + b"]" * 100_000, "not valid JSON"),
}


@pytest.mark.parametrize("content, why", list(BAD_FILES.values()), ids=list(BAD_FILES))
def test_a_bad_parameter_file_is_refused_whole_with_its_path_and_left_as_it_is(tmp_path, content, why):
    path = tmp_path / "params.json"
    path.write_bytes(content)
    with pytest.raises(ParameterError) as e:
        ParamStore(path)
    assert str(e.value).startswith(f"parameter file {path}: ") and why in str(e.value), str(e.value)
    assert path.read_bytes() == content


def test_a_directory_as_parameter_file_is_unreadable(tmp_path):
    with pytest.raises(ParameterError, match=rf"parameter file {tmp_path}: unreadable"):
        ParamStore(tmp_path)


def test_every_problem_in_a_file_is_reported_at_once(tmp_path):
    path = tmp_path / "params.json"
    path.write_text('{"POS_KX": 1e9, "NAV_ACC_RADD": 1, "POS_KV": 30, "COM_OBL_RC_ACT": 0.5}')
    with pytest.raises(ParameterError) as e:
        ParamStore(path)
    text = str(e.value)
    assert "POS_KX: 1e+09 outside" in text and "unknown parameter 'NAV_ACC_RADD' (did you mean NAV_ACC_RAD?)" in text
    assert "COM_OBL_RC_ACT: 0.5 is not an integer" in text and "POS_KV" not in text  # the good one is not a problem


file_values = st.one_of(st.floats(), st.floats(0.1, 1000.0), st.integers(-3, 3), st.integers(-10**30, 10**30),
                        not_numbers)


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.sampled_from([*BY_NAME, "POS_KXX", "pos_kx", ""]), file_values, max_size=6))
def test_a_parameter_file_loads_exactly_when_every_entry_is_valid_and_is_never_changed(entries):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "params.json"
        path.write_text(json.dumps(entries))
        content = path.read_bytes()
        bad = [n for n, v in entries.items() if n not in BY_NAME or not _valid(BY_NAME[n], v)]
        # every entry valid, the values must also agree with one another (the box fence's MIN below its MAX)
        disagree = not bad and cross_check({**{s.name: float(s.default) for s in SPECS},
                                            **{n: float(v) for n, v in entries.items()}}) != ""
        try:
            store = ParamStore(path)
        except ParameterError as exc:
            assert bad or disagree, f"{entries} refused: {exc}"
            assert str(exc).startswith(f"parameter file {path}: ")
            assert all(repr(n) in str(exc) or f"{n}: " in str(exc) for n in bad), (bad, str(exc))
            assert not disagree or "must be below" in str(exc), str(exc)
        else:
            assert not bad and not disagree, f"{entries} loaded"
            for s in SPECS:
                assert _same(store[s.name], float(entries.get(s.name, s.default)))
            assert store.version == 0
        assert path.read_bytes() == content


def test_the_autopilot_refuses_a_bad_parameter_file_at_start_without_a_traceback(tmp_path):
    """It reports the file and the problem and exits 2 before it opens its Zenoh session, as the
    bridge does for a bad key file; the file stays as the operator wrote it."""
    path = tmp_path / "params-0.json"
    content = '{"POS_KX": 90, "POS_KV": 1e9}\n'
    path.write_text(content)
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    for extra in ([], ["--param", "POS_KX=abc"]):
        args = extra or ["--params", str(path)]
        r = subprocess.run([sys.executable, "-m", "autopilot.process", "--vehicle-id", "93", *args],
                           capture_output=True, text=True, timeout=120, cwd=str(root), env=env,
                           stdin=subprocess.DEVNULL)
        out = r.stdout + r.stderr
        assert r.returncode == 2, (r.returncode, out[-2000:])
        assert "Traceback" not in out, out[-2000:]
        if extra:
            assert "POS_KX: 'abc' is not a number" in out, out[-2000:]
        else:
            assert f"parameter file {path}: POS_KV: 1e+09 outside [0.1, 200]" in out, out[-2000:]
    assert path.read_text() == content


@pytest.mark.parametrize(("old", "new"), [(0, 5), (1, 4), (2, 3)])
def test_a_file_with_the_old_offboard_loss_action_is_read_with_pxs_name_and_value(tmp_path, old, new):
    """COM_OBL_ACT (0 hold, 1 land, 2 return) became PX4's COM_OBL_RC_ACT (5 hold, 4 land, 3 return)."""
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"COM_OBL_ACT": old, "POS_KX": 90}))
    store = ParamStore(path)
    assert store.get("COM_OBL_RC_ACT") == new and store.get("POS_KX") == 90.0
    with pytest.raises(ParameterError, match="unknown parameter 'COM_OBL_ACT'"):
        store.get("COM_OBL_ACT")


def test_the_gains_have_one_source() -> None:
    """The controller's default gains (autopilot/config.py) are the run-time parameters' defaults
    (autopilot/params.py), field by field, as the autopilot builds them from its parameters."""
    from dataclasses import fields

    import numpy as np

    from autopilot.config import ControllerGains
    from autopilot.core import gains_from
    from autopilot.params import ParamStore

    built, default = gains_from(ParamStore(None)), ControllerGains()
    for f in fields(ControllerGains):
        assert np.array_equal(getattr(built, f.name), getattr(default, f.name)), f.name
    assert tuple(default.K_Q) == (2.1938, 2.2607, 3.6840) and default.k_x == 100.0  # Section V's printed
