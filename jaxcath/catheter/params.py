"""Design parameters as numbers: the lengths and diameters a configuration is built from, and
the differentiable map from them to its rows (the fit's geometry and the mesh).

:func:`pack_designs` and :func:`~jaxcath.catheter.mesh.pack_meshes` turn a configuration into
padded rows on the host; for gradients (``jaxcath sensitivity``, ``jaxcath optimize``) the same
rows are needed as JAX functions of the parameters. :class:`DesignParams` holds the static part
(which parameter sets each part's length and diameter, where each sample and mesh ring sits as
a fraction of its part, the unit cross-section offsets), :func:`design_rows` the map for one
configuration. The sample and ring *counts* are topology, fixed at the packed design: a length
change moves the samples along the part instead of adding one (``pack_designs`` adds one at
every multiple of ``design.point_spacing_mm``, a step the gradient does not see).

The parameter vector of a configuration, :func:`parameter_names` order (K = the padded
actuator count):

``actuator_1_length_mm .. actuator_K_length_mm`` (proximal first; absent slots masked),
``components.{force,ivus,valve,spacer}.{length_mm,diameter_mm}``,
``components.actuator_diameter_mm``, ``design.delta_mm`` (eq. 8's R_min rule).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ..config import ComponentsConfig, DesignConfig
from .design import KIND_INDEX, DesignBatch
from .mesh import MeshBatch

__all__ = ["RIGID", "parameter_names", "DesignParams", "design_parameters", "design_rows"]

#: The rigid components, in parameter order.
RIGID = ("force", "ivus", "valve", "spacer")


def parameter_names(K: int) -> tuple[str, ...]:
    """The design parameters of a batch with K actuator slots, in vector order."""
    rigid = [f"components.{c}.{q}" for c in RIGID for q in ("length_mm", "diameter_mm")]
    return tuple(
        [f"actuator_{k + 1}_length_mm" for k in range(K)]
        + rigid
        + ["components.actuator_diameter_mm", "design.delta_mm"]
    )


@dataclass(frozen=True)
class DesignParams:
    """Static description of C configurations' rows as functions of their parameters (numpy).

    Attributes
    ----------
    names : (NPAR,) str
        :func:`parameter_names`.
    value : (C, NPAR) float, mm
        Each configuration's parameter values.
    present : (C, NPAR) bool
        Parameters the configuration has (an absent actuator slot is not).
    length_of : (C, NP) int
        Parameter giving each part's length (-1 for padding parts, length 0).
    diameter_of : (C, NP) int
        Parameter giving each part's diameter (-1 for padding).
    sample_frac : (C, P) float
        Each centre-line sample's arc length as a fraction of its part's length.
    ring_frac : (C, R) float
        The same for each mesh ring.
    radial_unit : (C, V, 2) float
        Each mesh vertex's cross-section offset divided by its part's radius.
    vertex_part : (C, V) int
        Part of each mesh vertex.
    actuator_param : (C, K) int
        Parameter index of each actuator slot's length.
    """

    names: tuple[str, ...]
    value: np.ndarray
    present: np.ndarray
    length_of: np.ndarray
    diameter_of: np.ndarray
    sample_frac: np.ndarray
    ring_frac: np.ndarray
    radial_unit: np.ndarray
    vertex_part: np.ndarray
    actuator_param: np.ndarray


def design_parameters(
    batch: DesignBatch, meshes: MeshBatch, comps: ComponentsConfig, design: DesignConfig
) -> DesignParams:
    """The :class:`DesignParams` of a packed batch and its meshes."""
    C, K = batch.actuator_length.shape
    names = parameter_names(K)
    col = {n: i for i, n in enumerate(names)}
    rigid = [getattr(comps, c) for c in RIGID]
    base = np.array(
        [v for c in rigid for v in (c.length_mm, c.diameter_mm)] + [comps.actuator_diameter_mm, design.delta_mm]
    )
    value = np.concatenate([batch.actuator_length, np.tile(base, (C, 1))], axis=1)
    present = np.concatenate([batch.actuator_mask, np.ones((C, len(base)), bool)], axis=1)
    kind_name = {KIND_INDEX[k]: k for k in RIGID}
    length_of = np.full(batch.part_kind.shape, -1, np.int64)
    diameter_of = np.full(batch.part_kind.shape, -1, np.int64)
    for (ci, i), kind in np.ndenumerate(batch.part_kind):
        if not batch.part_mask[ci, i]:
            continue
        if batch.part_actuator[ci, i] >= 0:
            length_of[ci, i] = batch.part_actuator[ci, i]
            diameter_of[ci, i] = col["components.actuator_diameter_mm"]
        else:
            length_of[ci, i] = col[f"components.{kind_name[kind]}.length_mm"]
            diameter_of[ci, i] = col[f"components.{kind_name[kind]}.diameter_mm"]
    # the packed rows must be what the parameters say (a config that changed a part after
    # packing would make every gradient wrong)
    rows = np.take_along_axis(value, np.maximum(length_of, 0), axis=1) * (length_of >= 0)
    if not np.allclose(rows, batch.part_length):
        raise ValueError("the design batch does not match its components config")

    def frac(s, part):
        length = np.take_along_axis(batch.part_length, part, axis=1)
        return np.where(length > 0, s / np.where(length > 0, length, 1.0), 0.0)

    radius = np.take_along_axis(batch.part_radius, meshes.part, axis=1)
    radial_unit = np.where(radius[..., None] > 0, meshes.radial / np.maximum(radius, 1e-12)[..., None], 0.0)
    return DesignParams(
        names=names,
        value=value,
        present=present,
        length_of=length_of,
        diameter_of=diameter_of,
        sample_frac=frac(batch.sample_s, batch.sample_part),
        ring_frac=frac(meshes.ring_s, meshes.ring_part),
        radial_unit=radial_unit,
        vertex_part=meshes.part.astype(np.int64),
        actuator_param=np.tile(np.arange(K), (C, 1)),
    )


def design_rows(
    p,
    length_of,
    diameter_of,
    sample_part,
    sample_frac,
    ring_part,
    ring_frac,
    vertex_part,
    radial_unit,
    actuator_mask,
    delta_index: int,
):
    """One configuration's rows at parameters ``p`` (NPAR,) (JAX, differentiable in ``p``).

    The static arguments are the configuration's rows of :class:`DesignParams` and of the
    design batch and meshes (``sample_part`` (P,), ``ring_part`` (R,), ``actuator_mask`` (K,)).

    Returns
    -------
    part_length : (NP,) mm
    sample_s : (P,) mm
    kappa_max : (K,) 1/mm, ``2 pi / (L_k + delta)`` (eq. 8)
    ring_s : (R,) mm
    radial : (V, 2) mm
    """
    part_length = jnp.where(length_of >= 0, p[jnp.maximum(length_of, 0)], 0.0)
    part_radius = jnp.where(diameter_of >= 0, 0.5 * p[jnp.maximum(diameter_of, 0)], 0.0)
    K = actuator_mask.shape[0]
    lengths = p[:K]
    kappa_max = jnp.where(actuator_mask, 2 * jnp.pi / (jnp.where(actuator_mask, lengths, 1.0) + p[delta_index]), 0.0)
    return (
        part_length,
        sample_frac * part_length[sample_part],
        kappa_max,
        ring_frac * part_length[ring_part],
        radial_unit * part_radius[vertex_part][:, None],
    )
