"""The benchmark's SLSQP reference (paper's (R, eta) convention, numpy) against the package."""

import importlib.util
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcath.catheter.design import enumerate_configurations, pack_designs
from jaxcath.catheter.kinematics import chain_points, quat_exp
from jaxcath.config import ComponentsConfig, DesignConfig

_spec = importlib.util.spec_from_file_location(
    "slsqp_reference", Path(__file__).resolve().parents[1] / "benchmarks" / "slsqp_reference.py"
)
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)


@pytest.mark.slow
def test_paper_convention_twin_matches_package_kinematics():
    configs = [
        c
        for c in enumerate_configurations(ComponentsConfig(), DesignConfig())
        if c.name in ("mvmif-40-10", "mmvif-30-70", "vmif-20")
    ]
    b = pack_designs(configs, DesignConfig(), n_parts=9, n_actuators=2)
    rng = np.random.default_rng(3)
    for ci in range(len(configs)):
        q = np.asarray(quat_exp(jnp.array(rng.normal(size=3))), float)
        w = rng.normal(scale=0.03, size=(2, 2)) * b.actuator_mask[ci][:, None]
        origin = rng.normal(size=3) * 5
        got = np.asarray(
            chain_points(
                jnp.array(q, jnp.float32),
                jnp.array(origin, jnp.float32),
                jnp.array(w, jnp.float32),
                jnp.array(b.part_length[ci], jnp.float32),
                jnp.array(b.part_actuator[ci]),
                jnp.array(b.sample_part[ci]),
                jnp.array(b.sample_s[ci], jnp.float32),
            )
        )[b.sample_mask[ci]]
        n = int(b.actuator_mask[ci].sum())
        radius, eta = ref.w_to_paper(w, n)
        m = b.sample_mask[ci]
        want = ref.catheter_points(
            q,
            radius,
            eta,
            b.part_length[ci][b.part_mask[ci]],
            b.part_actuator[ci][b.part_mask[ci]],
            b.sample_part[ci][m],
            b.sample_s[ci][m],
            origin,
        )
        np.testing.assert_allclose(got, want, atol=2e-3)  # float32 package vs float64 numpy, mm
