"""The solver's size classes (``fit.size_classes``): one compiled program per class of catheter
length, each padded only to its longest member. A class must hold its configurations' samples
and windows, come from the design space alone (never from the subset a sweep holds), give a
configuration the same bits in any sweep, and agree with the one-program solve."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SMALL_OVERRIDES

from jaxcath.anatomy.builtin import builtin_aorta
from jaxcath.config import load_config
from jaxcath.fit.problem import window_size
from jaxcath.study.stages import build_problems

BASE = [o for o in SMALL_OVERRIDES if not o.startswith("design.only=")]


@pytest.mark.slow
def test_classes_hold_their_configurations_and_ignore_the_subset():
    """Three actuators at 5 mm steps (6,447 configurations): auto gives 3 classes, every
    configuration's samples and window fit its class, the last class is the full padding, and
    a ``design.only`` subset gets the same classes and the same class per configuration. The
    paper's design space (110 configurations) keeps one program."""
    aorta = builtin_aorta()
    big = ["design.max_actuators=3", "design.length_step_mm=5"]
    full = build_problems(load_config(None, big), [aorta])
    assert len(full.classes) == 3 and full.classes[-1] == (full.batch.sample_part.shape[1], full.window)
    P = np.array([p for p, _ in full.classes])[full.config_class]
    T = np.array([t for _, t in full.classes])[full.config_class]
    assert np.all(full.batch.sample_mask.sum(axis=1) <= P)
    cl = full.centerlines[0]
    for c in range(0, full.batch.n_configs, 37):
        assert window_size(float(full.batch.length[c]), cl) <= T[c]
    assert np.all(np.diff(full.config_class[np.argsort(full.batch.length, kind="stable")]) >= 0)
    names = [str(full.batch.names[i]) for i in (0, 2000, 6000)]
    sub = build_problems(load_config(None, [*big, f"design.only={','.join(names)}"]), [aorta])
    assert sub.classes == full.classes
    want = [int(full.config_class[list(full.batch.names).index(n)]) for n in names]
    assert list(sub.config_class) == want
    assert len(build_problems(load_config(None, []), [aorta]).classes) == 1


def test_a_configuration_gets_the_same_bits_in_any_subset(small_run):
    """With 3 classes on the paper's design space: a configuration's results are the same bits
    alone and beside one of another class, the second sweep compiles nothing new, and the
    results agree with the one-program sweep of the shared fixture."""
    from jaxcath.fit import runner
    from jaxcath.study.sweep import run_sweep

    cfg = lambda only: load_config(None, [*BASE, "fit.size_classes=3", f"design.only={only}"])
    both = run_sweep(cfg("vmif-20,mvmif-60-10"))
    n_programs = len(runner._COMPILED)
    alone = run_sweep(cfg("vmif-20"))
    assert len(runner._COMPILED) == n_programs  # its class's program was compiled by the first
    sel = both.c == list(both.batch.names).index("vmif-20")
    for f in ("j", "q", "w", "objective", "solver_objective", "penetration", "status"):
        np.testing.assert_array_equal(getattr(both, f)[sel], getattr(alone, f), err_msg=f)
    # against one program (padded to the whole design space): the same fits up to float32
    # rounding, which the accept/reject steps can amplify in a few problems
    one = small_run.result
    ref = one.c == list(one.batch.names).index("vmif-20")
    np.testing.assert_array_equal(one.j[ref], alone.j)
    rel = np.abs(alone.objective - one.objective[ref]) / np.maximum(one.objective[ref], 1e-9)
    assert np.median(rel) < 1e-3 and np.mean(rel < 0.05) > 0.95
    i1, i2 = list(one.batch.names).index("vmif-20"), list(alone.batch.names).index("vmif-20")
    assert abs(alone.scores.theta[i2] - one.scores.theta[i1]) < 0.02 * one.scores.theta[i1]
