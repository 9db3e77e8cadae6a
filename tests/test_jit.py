"""The kernel registry (tricopter_common/jit.py): declared types only, the cache check, the compiler CLI."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from autopilot.kernels import ALL, ESTIMATOR, ESTIMATOR_OUTDOOR
from plant.kernels import PLANT, SENSORS
from tests.procs import ROOT
from tricopter_common import jit

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py


def run(code: str, cache_dir) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(cache_dir))
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=300, check=True).stdout


def test_the_cache_check_tells_missing_kernels_then_the_cli_compiles_them(tmp_path):
    check = ("from tricopter_common import jit; p = jit.load(['tricopter_common.vec3'], compile=False); "
             "print(p.done, p.total, p.compiled, p.missing)")
    assert run(check, tmp_path).split()[:3] == ["0", str(jit.count(["tricopter_common.vec3"])), "0"]
    out = subprocess.run([sys.executable, "-m", "tricopter_common.jit", "tricopter_common.vec3"], cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(tmp_path)),
                         capture_output=True, text=True, timeout=300, check=True).stdout.splitlines()
    n = jit.count(["tricopter_common.vec3"])
    assert out[-1].split()[:4] == ["done", str(n), str(n), str(n)]  # every one compiled, with a line each
    assert len(out) == n + 1 and out[0].split()[:2] == ["1", str(n)]
    done, total, compiled, missing = run(check, tmp_path).strip().split(maxsplit=3)
    assert (done, total, compiled, missing) == (str(n), str(n), "0", "[]")  # now all from the cache


def test_one_specialisation_per_declared_type_even_after_a_flight():
    from sitl.warm_jit import fly

    reached = fly()
    assert abs(reached["roll_deg"] - 90.0) < 1.0 and reached["landed_armed"] == 0.0
    for k in jit.kernels_of(PLANT + ALL):
        assert len(k.dispatcher.overloads) == len(k.signatures), f"{k.module}.{k.name}: {k.dispatcher.signatures}"


def test_a_call_with_other_types_is_an_error_not_a_compile():
    from plant.dynamics import pack_plant
    from plant.integrator import advance, new_work
    from plant.state import make_state
    from tricopter_common.params import sitl_plant

    y = make_state(x=(0.0, 0.0, 1.0)).astype(np.float32)  # float32: not a declared type
    with pytest.raises(TypeError):
        advance(0.0, y, np.zeros(9), pack_plant(sitl_plant()), 5e-4, 2, new_work())
    assert len(advance.overloads) == 1


def test_every_product_kernel_module_is_in_a_kernel_set():
    declared = set(jit._REGISTRY)
    sets = set(PLANT) | set(SENSORS) | set(ALL) | set(ESTIMATOR)
    assert declared <= sets, declared - sets


def test_two_processes_starting_together_compile_a_module_once(tmp_path):
    """A cold start's plant and autopilot both need vec3: one compiles it, the other waits for
    the module's lock and loads it from the cache (each kernel compiled once in all)."""
    code = ("from tricopter_common import jit; p = jit.load(('tricopter_common.vec3',)); "
            "print(p.compiled, p.total)")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
             for _ in range(2)]
    try:
        outs = [p.communicate(timeout=300)[0].split() for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert all(p.returncode == 0 for p in procs)
    total = jit.count(("tricopter_common.vec3",))
    assert sorted(int(o[0]) for o in outs) == [0, total] and all(int(o[1]) == total for o in outs)


def test_a_variant_is_compiled_only_when_asked_for():
    """The indoor estimator (ESTIMATOR) loads none of the outdoor variant's kernels (GNSS,
    barometer, magnetometer), compiled or from the cache: a fresh process. Then the outdoor
    variant adds exactly its own signatures, and each entry point is the one of its variant."""
    code = (
        "from tricopter_common import jit; from autopilot import estimator as e; "
        "from autopilot.kernels import ESTIMATOR, ESTIMATOR_OUTDOOR; "
        "p = jit.load(ESTIMATOR); print(p.total, len(e.gnss_rows.overloads), len(e.estimate.overloads)); "
        "q = jit.load(ESTIMATOR_OUTDOOR); print(q.total, len(e.gnss_rows.overloads), len(e.estimate.overloads)); "
        "print(jit.entry(e.estimate) is not jit.entry(e.estimate, 'outdoor'))")
    env = dict(os.environ, PYTHONPATH=str(ROOT))  # the suite's JIT cache: loaded, or compiled once
    lines = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True,
                           timeout=600, check=True).stdout.split("\n")
    indoor, outdoor = [int(v) for v in lines[0].split()], [int(v) for v in lines[1].split()]
    n_in = jit.count(ESTIMATOR)
    n_out = jit.count(("autopilot.estimator:outdoor",))
    assert n_out >= 10 and jit.count(ESTIMATOR_OUTDOOR) == n_in + n_out
    assert indoor == [n_in, 0, 1]  # gnss_rows: not there indoors
    assert outdoor == [n_in + n_out, 1, 2]
    assert lines[2] == "True"


def test_a_variant_entry_point_must_be_loaded_and_declared():
    from autopilot import estimator as e

    with pytest.raises(RuntimeError, match="signatures of variant nope"):
        jit.entry(e.estimate, "nope")
