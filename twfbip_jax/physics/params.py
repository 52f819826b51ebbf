"""Physical parameters of the robot as one `equinox.Module` pytree.

Every field is in SI units and carries its constraint (see `constraints.py`).
`Params.paper()` gives the model's defaults (docs/model.md): Table I of the paper plus the
values marked *assumed* there. Derived quantities (bending stiffness, mass per length,
...) are functions of the fields, never stored, so they cannot drift from them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from twfbip_jax.physics.constraints import (
    AbstractConstraint,
    bounded_field,
    non_negative_field,
    positive_field,
    real_field,
)


class ParameterError(ValueError):
    """A parameter value, name or shape is not acceptable."""


# The *assumed* d31 of the model (docs/model.md; Macro Fiber Composite, P2 type, high field), used
# only to build the default piezo gain `gamma`.
D31_ASSUMED = 2.1e-10  # m/V
# The stepped basis and the tabulated beta_i L go to 8 modes; more than 8 uniform
# modes resolve nothing a 1 kHz log could see (docs/basis.md).
MAX_MODES = 8


def check_n_modes(n_modes, what: str = "number of modes") -> int:
    """`n_modes` as an int in 1..MAX_MODES, or `ParameterError` naming `what`."""
    if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or not 1 <= n_modes <= MAX_MODES:
        raise ParameterError(f"{what} must be an integer in 1..{MAX_MODES}, got {n_modes!r}")
    return int(n_modes)


def _has_bool(value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return isinstance(value, np.ndarray) and value.dtype == bool


class Params(eqx.Module):
    """Parameters of the two-wheeled two-flexible-beam robot (SI units).

    Beam (Table I): `L` beam length [m], `t_b` thickness [m], `b` width [m],
    `E_b` Young's modulus [Pa], `rho_b` density [kg/m^3].
    Piezo patch (Table I): `L_p` patch length from the clamp [m], `t_p` thickness [m],
    `b_p` width [m], `E_p` Young's modulus [Pa], `rho_p` density [kg/m^3].
    `zeta` modal damping ratios [-], shape `(2, n)`: beam j, mode i. Its shape sets `n`.
    `gamma` piezo moment per volt [N m/V], shape `(2,)`, one per beam.
    Base (assumed): `g` gravity [m/s^2], `r_w` wheel radius [m], `a` half spacing of
    the bases (wheel at `2a` from the centre) [m], `m_w` wheel mass [kg], `m_b` base
    mass [kg], `I_wy` wheel spin inertia [kg m^2], `I_wz` wheel yaw inertia [kg m^2],
    `I_by` base tilt inertia [kg m^2], `I_bz` base yaw inertia [kg m^2].
    Motors (assumed): `R_a` armature resistance [ohm], `K_t` torque constant [N m/A],
    `K_B` back-EMF constant [V s/rad], `k_theta` gain of the paper's motor law [V/rad].
    Sensors (assumed): `x_gauge` position of the strain gauges from the root [m], on the
    bare beam (`L_p < x_gauge < L`; docs/model.md, Sensors).
    """

    L: Float[Array, ""] = positive_field("m")
    t_b: Float[Array, ""] = positive_field("m")
    b: Float[Array, ""] = positive_field("m")
    E_b: Float[Array, ""] = positive_field("Pa")
    rho_b: Float[Array, ""] = positive_field("kg/m^3")
    L_p: Float[Array, ""] = positive_field("m")
    t_p: Float[Array, ""] = positive_field("m")
    b_p: Float[Array, ""] = positive_field("m")
    E_p: Float[Array, ""] = non_negative_field("Pa")
    rho_p: Float[Array, ""] = non_negative_field("kg/m^3")
    zeta: Float[Array, "2 n"] = bounded_field(0.0, 1.0, "-")
    gamma: Float[Array, "2"] = real_field("N m/V")
    g: Float[Array, ""] = non_negative_field("m/s^2")
    r_w: Float[Array, ""] = positive_field("m")
    a: Float[Array, ""] = positive_field("m")
    m_w: Float[Array, ""] = positive_field("kg")
    m_b: Float[Array, ""] = positive_field("kg")
    I_wy: Float[Array, ""] = positive_field("kg m^2")
    I_wz: Float[Array, ""] = non_negative_field("kg m^2")
    I_by: Float[Array, ""] = positive_field("kg m^2")
    I_bz: Float[Array, ""] = non_negative_field("kg m^2")
    R_a: Float[Array, ""] = positive_field("ohm")
    K_t: Float[Array, ""] = non_negative_field("N m/A")
    K_B: Float[Array, ""] = non_negative_field("V s/rad")
    k_theta: Float[Array, ""] = real_field("V/rad")
    x_gauge: Float[Array, ""] = positive_field("m")

    def __check_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise `ParameterError` naming the first field out of its constraint.

        Only concrete values can be checked; traced ones (inside jit/vmap/grad) come
        from values that were checked on the way in. `simulate` calls this too, for
        parameters built past the constructor (`equinox.tree_at`).
        """
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(self)):
            return
        for f in dataclasses.fields(self):
            value = np.asarray(getattr(self, f.name))
            if not np.all(np.isfinite(value)):
                raise ParameterError(f"parameter {f.name!r} must be finite, got {value.tolist()}")
            constraint: AbstractConstraint = f.metadata["constraint"]
            if not constraint.check(value):
                raise ParameterError(
                    f"parameter {f.name!r} must be {constraint.description} "
                    f"[{f.metadata['unit']}], got {value.tolist()}"
                )
        if np.any(np.asarray(self.L_p) >= np.asarray(self.L)):
            raise ParameterError(
                f"parameter 'L_p' (patch length {float(np.max(self.L_p))} m) must be shorter "
                f"than 'L' (beam length {float(np.min(self.L))} m)"
            )
        if np.any(np.asarray(self.x_gauge) <= np.asarray(self.L_p)) or np.any(np.asarray(self.x_gauge) >= np.asarray(self.L)):
            raise ParameterError(
                f"parameter 'x_gauge' (strain gauge at {float(np.max(self.x_gauge))} m) must lie on the bare beam, "
                f"between the patch end 'L_p' ({float(np.max(self.L_p))} m) and the tip 'L' ({float(np.min(self.L))} m)"
            )

    def admissible(self) -> Bool[Array, ""]:
        """Whether every field is finite and within its constraint, as a (traceable) array.

        The traced counterpart of `validate`: under `vmap` it marks the invalid
        elements of a batch, which `simulate` then does not integrate.
        """
        ok = jnp.asarray(True)
        for f in dataclasses.fields(self):
            value = jnp.asarray(getattr(self, f.name))
            ok = ok & jnp.all(jnp.isfinite(value) & f.metadata["constraint"].admits(value))
        L_p, L, x_gauge = jnp.asarray(self.L_p), jnp.asarray(self.L), jnp.asarray(self.x_gauge)
        return ok & jnp.all(L_p < L) & jnp.all((L_p < x_gauge) & (x_gauge < L))

    @property
    def n_modes(self) -> int:
        return self.zeta.shape[-1]

    @classmethod
    def paper(cls, n_modes: int = 2) -> "Params":
        """The model's defaults (docs/model.md: Table I + the marked assumptions) with `n_modes` modes."""
        check_n_modes(n_modes, "n_modes")
        t_b, t_p, b_p, E_p = 0.5e-3, 0.3e-3, 23e-3, 30.33e9
        zbar = (t_b + t_p) / 2
        gamma = E_p * D31_ASSUMED * b_p * zbar
        zeta = np.full((2, n_modes), 0.015)
        zeta[:, 0] = 0.0058
        m_w, r_w = 0.05, 0.04
        f = jnp.asarray
        return cls(
            L=f(271.46e-3), t_b=f(t_b), b=f(25.65e-3), E_b=f(70e9), rho_b=f(2700.0),
            L_p=f(38e-3), t_p=f(t_p), b_p=f(b_p), E_p=f(E_p), rho_p=f(5440.0),
            zeta=f(zeta), gamma=f(np.full(2, gamma)),
            g=f(9.81), r_w=f(r_w), a=f(0.05), m_w=f(m_w), m_b=f(0.3),
            I_wy=f(m_w * r_w**2 / 2), I_wz=f(m_w * r_w**2 / 4), I_by=f(1e-3), I_bz=f(1e-3),
            R_a=f(5.0), K_t=f(0.02), K_B=f(0.02), k_theta=f(1e-2),
            # 12 mm past the patch end: on the bare beam, where mode 1 strains it most.
            x_gauge=f(0.05),
        )

    @staticmethod
    def names() -> list[str]:
        return [f.name for f in dataclasses.fields(Params)]

    @staticmethod
    def unit(name: str) -> str:
        return {f.name: f.metadata["unit"] for f in dataclasses.fields(Params)}[name]

    @staticmethod
    def constraint(name: str) -> AbstractConstraint:
        return {f.name: f.metadata["constraint"] for f in dataclasses.fields(Params)}[name]

    def replace(self, **overrides: Any) -> "Params":
        """A copy with fields replaced by name; names, shapes and values are checked.

        `zeta` may be given with a new number of modes `n` (shape `(2, n)`); every
        other field keeps its shape.
        """
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for name, value in overrides.items():
            if name not in values:
                raise ParameterError(
                    f"unknown parameter {name!r}; valid names: {', '.join(self.names())}"
                )
            if _has_bool(value):  # True would pass as 1.0: a JSON true is not a number
                raise ParameterError(f"parameter {name!r} must be numeric, got {value!r}")
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ParameterError(
                    f"parameter {name!r} must be numeric, got {value!r}"
                ) from None
            expected = np.shape(values[name])
            if name == "zeta":
                ok = arr.ndim == 2 and arr.shape[0] == 2 and 1 <= arr.shape[1] <= MAX_MODES
                expected_txt = f"(2, n) with n in 1..{MAX_MODES}"
            else:
                ok = arr.shape == expected
                expected_txt = str(expected)
            if not ok:
                raise ParameterError(
                    f"parameter {name!r} must have shape {expected_txt}, got {arr.shape}"
                )
            values[name] = jnp.asarray(arr)
        return Params(**values)

    def with_modes(self, n_modes: int) -> "Params":
        """Change the number of modes: keeps the given ratios, pads with the last one."""
        check_n_modes(n_modes)
        z = np.asarray(self.zeta)
        # docs/model.md: modes above the second default to a ratio of 0.015.
        new = np.concatenate([z, np.full((2, max(0, n_modes - z.shape[1])), 0.015)], axis=1)
        new = new[:, :n_modes]
        return self.replace(zeta=new)

    @classmethod
    def from_overrides(
        cls, overrides: Mapping[str, Any] | str | os.PathLike | None = None, n_modes: int | None = None
    ) -> "Params":
        """Paper defaults with overrides from a dict or a JSON file of `{name: value}`.

        The number of modes is `n_modes`, or the width of an overriding `zeta`
        (`(2, n)`), or 2; a `zeta` that disagrees with `n_modes` is an error.
        """
        if isinstance(overrides, (str, os.PathLike)):
            overrides = read_overrides(overrides)
        overrides = dict(overrides or {})
        n = None if n_modes is None else check_n_modes(n_modes)
        if "zeta" in overrides:
            try:
                shape = np.shape(overrides["zeta"]) if not _has_bool(overrides["zeta"]) else ()
                got = str(shape)
            except ValueError:
                shape, got = (), "a ragged nested list"
            if len(shape) != 2 or shape[0] != 2:
                raise ParameterError(
                    f"parameter 'zeta' must have shape (2, n) with n in 1..{MAX_MODES}, got {got} "
                    "(e.g. [[0.01,0.02],[0.01,0.02]])"
                )
            if n is not None and shape[1] != n:
                raise ParameterError(f"parameter 'zeta' has {shape[1]} modes per beam but the number of modes is {n}")
            n = check_n_modes(shape[1], "zeta's number of modes")
        return cls.paper(2 if n is None else n).replace(**overrides)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python values (lists for arrays), JSON-serialisable."""
        return {name: np.asarray(getattr(self, name)).tolist() for name in self.names()}


def read_overrides(path: str | os.PathLike) -> dict[str, Any]:
    """`{name: value}` from a JSON parameter file; errors name the file."""
    try:
        with open(path) as fh:
            overrides = json.load(fh)
    except OSError as e:
        raise ParameterError(f"cannot read parameter file {os.fspath(path)!r}: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise ParameterError(f"parameter file {os.fspath(path)!r} is not valid JSON: {e}") from None
    if not isinstance(overrides, dict):
        raise ParameterError(f"parameter file {os.fspath(path)!r} must hold a JSON object {{name: value}}")
    return overrides


# --- derived quantities: functions of the fields, never stored ------------------

def beam_EI(p: Params) -> Float[Array, ""]:
    """Bending stiffness of the bare beam, E_b b t_b^3 / 12 [N m^2]."""
    return p.E_b * p.b * p.t_b**3 / 12


def patch_EI(p: Params) -> Float[Array, ""]:
    """Bending stiffness the patch adds on [0, L_p]: E_p (b_p t_p^3/12 + b_p t_p zbar^2)."""
    zbar = (p.t_b + p.t_p) / 2
    return p.E_p * (p.b_p * p.t_p**3 / 12 + p.b_p * p.t_p * zbar**2)


def beam_mu(p: Params) -> Float[Array, ""]:
    """Mass per unit length of the bare beam, rho_b b t_b [kg/m]."""
    return p.rho_b * p.b * p.t_b


def patch_mu(p: Params) -> Float[Array, ""]:
    """Mass per unit length the patch adds on [0, L_p], rho_p b_p t_p [kg/m]."""
    return p.rho_p * p.b_p * p.t_p


def uniform_cantilever_hz(p: Params, beta_L) -> Float[Array, "n"]:
    """Analytic natural frequencies of the bare uniform clamped-free beam [Hz]."""
    return jnp.asarray(beta_L) ** 2 / p.L**2 * jnp.sqrt(beam_EI(p) / beam_mu(p)) / (2 * math.pi)


def stack_params(params_list: "list[Params]") -> Params:
    """One `Params` with a leading batch axis on every field, for `vmap`/`simulate_batch`."""
    if not params_list:
        raise ParameterError("stack_params needs at least one Params")
    shapes = {np.shape(p.zeta) for p in params_list}
    if len(shapes) != 1:
        raise ParameterError(f"stack_params: all Params must have the same number of modes, got zeta shapes {sorted(shapes)}")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params_list)
