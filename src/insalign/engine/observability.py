"""Observability of the stationary-alignment error model (``align observability``).

Long because: the rank test, the null vectors in words (every state group's partner terms) and the
Riccati degree of observability answer one question and share the scaled pair.

Method (details and references in ``docs/observability.md``). Sizes, names, units and slices are
those of the plan's state layout (``plan.layout``: the 12 assignment states, or 15 with
``filter.second_order``, whose c states add unobservable directions: docs §6):

* **Pair.** The continuous pair (F, H), linearised at the true attitude D_t^b. The engine's ZOH
  pair (Φ = e^{FT}, H) has the same rank (F's eigenvalues 0, ±jΩ, ±2jΩ are far below the
  Nyquist rate π/T, so sampling loses nothing), but its Krylov matrix [H; HΦ; …; HΦ¹¹] spans only
  0.44 s and is so ill-conditioned that a gap test on it returns 8 instead of 9.
* **Scaling.** ``Õ = W O S``: columns scaled by the P(0) σ of each state (S), rows so that
  each row of ``H S`` has unit norm (W; independent of R), and the k-th block ``H F^k`` weighted
  by ``τ^k/k!`` (the Taylor coefficients of ``H e^{F t}`` over a horizon τ). Row and column
  scalings do not change the rank, only the conditioning.
* **Rank test.** Singular values of Õ; the rank is set at the largest ratio s_i/s_{i+1} whose
  lower side is below ``REL_FLOOR · s_1`` (numerically zero); no such value means full rank.
* **Unobservable basis.** Right singular vectors of the zero singular values, mapped back to SI,
  rotated to a canonical form (ψ part = identity when the ψ block allows) and described in words
  with the bias and drift resolved in NED.
* **Individual observability.** State i is observable iff e_i ⟂ null(O); the reported weight is
  ``‖Ñᵀ e_i‖`` (0 = observable) with Ñ the orthonormal scaled null basis.
* **Degree of observability.** σ(T)/σ(0) after the horizon from the filter's own Riccati
  recursion (:mod:`insalign.engine.covariance`), plus the share of the final variance inherited from
  each P(0) term (the error distribution of PSINS ``kfstat``, Yan 2018).
* **Multi-position.** The stripped observability matrix (SOM) ``[Õ_1; Õ_2; …]`` of the
  piece-wise constant system (Goshen-Meskin & Bar-Itzhack 1992); its rank equals that of the
  total observability matrix when ``null(O_j) ⊂ null(F_j)`` for every segment, which is checked
  numerically (and the TOM rank is computed as a cross-check).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from insalign.core import text, units
from insalign.core.earth import OMEGA_IE
from insalign.core.rotations import C_ned_from_body_euler
from insalign.core.states import (
    ACCEL_INSTABILITY,
    CENTRE_GROUPS,
    DECLINATION,
    GYRO_INSTABILITY,
    HARD_IRON,
    LAYOUT,
    MISALIGNMENT,
    SECOND_ORDER,
    VELOCITY,
    StateGroup,
    StateLayout,
)
from insalign.engine.covariance import riccati
from insalign.physics.centre_motion import oscillator_matrix
from insalign.physics.error_model import system_matrix
from insalign.physics.measurements import Aiding
from insalign.scenario.config import Attitude, Scenario
from insalign.scenario.plan import Plan, make_plan

#: Singular values below REL_FLOOR · s_max are numerically zero. With the scaling above the
#: smallest observable singular value of this model is ≳ 1e-6 s_max and the zero ones ≲ 1e-16 s_max.
REL_FLOOR = 1e-11
#: A state whose null-space weight is below this is individually observable.
NULL_WEIGHT_TOL = 1e-6
#: Bounds of the time scale τ of the Krylov weights (s): τ = horizon clamped to [60 s, 1/Ω_ie].
TAU_MIN_S, TAU_MAX_S = 60.0, 1.0 / OMEGA_IE

NED = ("N", "E", "D")


# ------------------------------------------------------------------------------------------ matrices

def observability_matrix(F: np.ndarray, H: np.ndarray, tau: float = 1.0) -> np.ndarray:
    """``[H; H F τ; H (F τ)²/2!; …; H (F τ)^{n−1}/(n−1)!]`` (unscaled states; τ = 1 gives the textbook O)."""
    n = F.shape[0]
    blocks, M = [], np.asarray(H, float)
    for k in range(n):
        blocks.append(M / math.factorial(k))
        M = M @ (F * tau)
    return np.vstack(blocks)


def scaled_observability_matrix(F: np.ndarray, H: np.ndarray, sigma: np.ndarray, tau: float) -> np.ndarray:
    """``W O S``: columns by the state scale σ (P(0) σ); W makes every row of ``H S`` a unit row.

    W does not depend on R: the rank is a structural property, and weighting by R^{-1/2} would
    push the magnetometer rows towards the numerical floor whenever σ_v ≪ σ_mag in state units.
    """
    sigma = np.asarray(sigma, float)
    HS = np.asarray(H, float) * sigma[None, :]
    norms = np.linalg.norm(HS, axis=1)
    if np.any(norms == 0.0):
        raise ValueError("H has a zero row")
    w = np.tile(1.0 / norms, F.shape[0])
    return observability_matrix(F, H, tau) * w[:, None] * sigma[None, :]


@dataclass(frozen=True)
class RankTest:
    """Singular values (descending) of the scaled matrix and the gap decision."""

    singular_values: np.ndarray
    rank: int
    gap_ratio: float            #: s_rank / s_rank+1 at the chosen gap (inf if exactly zero; nan if full rank)
    rel_floor: float

    @property
    def relative(self) -> np.ndarray:
        return self.singular_values / self.singular_values[0]


def gap_rank(s: np.ndarray, rel_floor: float = REL_FLOOR) -> RankTest:
    """Rank at the largest singular-value gap whose lower side is numerically zero."""
    s = np.sort(np.asarray(s, float))[::-1]
    n = len(s)
    if n == 0 or s[0] == 0.0:
        return RankTest(s, 0, float("nan"), rel_floor)
    tiny = np.finfo(float).tiny
    ratios = s[:-1] / np.maximum(s[1:], tiny)
    cand = np.flatnonzero(s[1:] <= rel_floor * s[0])
    if cand.size == 0:
        return RankTest(s, n, float("nan"), rel_floor)
    i = int(cand[np.argmax(ratios[cand])])
    gap = float("inf") if s[i + 1] == 0.0 else float(ratios[i])
    return RankTest(s, i + 1, gap, rel_floor)


def svd_rank(O_scaled: np.ndarray, rel_floor: float = REL_FLOOR) -> tuple[RankTest, np.ndarray]:
    """Rank test and the orthonormal (scaled-coordinate) basis of the null space, (n, n − rank)."""
    _, s, Vt = np.linalg.svd(O_scaled)
    n = O_scaled.shape[1]
    full = np.zeros(n)
    full[: len(s)] = s
    test = gap_rank(full, rel_floor)
    return test, Vt[test.rank:].T.copy()


# ------------------------------------------------------------------------------------------ words

@dataclass
class NullVector:
    """One unobservable direction, canonical scaling (pivot = 1 rad, or unit rotation axis)."""

    si: np.ndarray                     #: n-vector, SI (body-resolved ∇, ε as in the state)
    pivot: str                         #: e.g. "ψ_N", or "rotation" for an axis description
    words: str
    relation: str                      #: e.g. "ψ_N = ∇_E/g" ("" if none)
    bias_ned: np.ndarray               #: ∇ resolved in NED per unit pivot, m/s²
    drift_ned: np.ndarray              #: ε resolved in NED per unit pivot, rad/s
    residual: float                    #: ‖Õ ũ‖ / (s_max ‖ũ‖)
    axis: np.ndarray | None = None     #: NED unit rotation axis (rotation description)
    layout: StateLayout = LAYOUT       #: the states of ``si``

    @property
    def pivot_group(self) -> StateGroup:
        """The group of the pivot (misalignment for a rotation ``ψ_rot``)."""
        if self.pivot == "ψ_rot":
            return MISALIGNMENT
        return self.layout.group_of(self.layout.labels.index(self.pivot))

    @property
    def angle_pivot(self) -> bool:
        return self.pivot_group is MISALIGNMENT

    def per_arcmin(self) -> np.ndarray:
        """The vector per 1 arcmin of pivot in engineer units (m/s, arcmin, mg, deg/h, µg).

        A pivot that is not an angle (``c_N`` …) is taken per 1 display unit of its group (µg):
        see :meth:`per_pivot_unit`.
        """
        if self.angle_pivot:
            return self.si * units.ARCMIN * self.layout.display_factors()
        return self.per_pivot_unit()

    def per_pivot_unit(self) -> np.ndarray:
        """The vector per 1 display unit of its pivot (arcmin for ψ, µg for c), engineer units."""
        if self.angle_pivot:
            return self.per_arcmin()
        return self.si / self.pivot_group.display_factor * self.layout.display_factors()


def _num(x: float) -> str:
    return f"{x:+.4g}".replace("-", "−")


def _coef(value: float, symbols: list[tuple[str, float]], unit_name: str, unit: float) -> tuple[str, str | None]:
    """Text of a coefficient: ``+g``, ``−Ω_D`` if it matches a symbol, else ``+0.3939 Ω_ie``."""
    for name, v in symbols:
        if v != 0.0 and abs(abs(value) - abs(v)) <= 1e-6 * abs(v):
            sign = "+" if value * v > 0 else "−"
            return f"{sign}{name}", (name if value * v > 0 else f"−{name}")
    return f"{_num(value / unit)} {unit_name}", None


def describe(u: np.ndarray, plan: Plan, C_ned_from_body: np.ndarray, pivot: str,
             with_psi: bool = True) -> tuple[str, str, np.ndarray, np.ndarray]:
    """Words for a null vector whose pivot component is 1: the partner terms resolved in NED.

    The layout is the plan's (``u`` has ``plan.layout.n`` components). A pivot of the group c
    (``c_N`` …, m/s²) has dimensionless ∇ and c partners; every other pivot is an angle (rad).
    """
    layout = plan.layout
    sl_v, sl_psi = layout.slice(VELOCITY), layout.slice(MISALIGNMENT)
    g = plan.gravity_mps2
    Wn, Wd = plan.earth_rate_ned_rps[0], plan.earth_rate_ned_rps[2]
    # the instability states enter ΔV̇, ψ̇ as the turn-on bias does: what a null vector moves is the sum
    gm = layout.has(ACCEL_INSTABILITY)
    gm_a = u[layout.slice(ACCEL_INSTABILITY)] if gm else 0.0
    gm_g = u[layout.slice(GYRO_INSTABILITY)] if gm else 0.0
    bias_n = C_ned_from_body @ (u[layout.slice("accel_bias")] + gm_a)
    drift_n = C_ned_from_body @ (u[layout.slice("gyro_drift")] + gm_g)
    c_n = u[layout.slice(SECOND_ORDER)] if layout.has(SECOND_ORDER) else np.zeros(0)
    c_pivot = layout.has(SECOND_ORDER) and pivot in layout.group(SECOND_ORDER.name).labels
    parts, partners = [], []
    scale = max(np.max(np.abs(u[sl_psi])), np.max(np.abs(bias_n)) / g, np.max(np.abs(drift_n)) / OMEGA_IE,
                np.max(np.abs(u[sl_v])), *(np.abs(c_n) / g))
    if c_pivot:
        scale *= g                               # the pivot (1 m/s²) is 1/g in these units
    where = ("north", "east", "down")
    for c, name in zip(u[sl_v], layout.labels[sl_v], strict=True):
        if abs(c) > 1e-9 * scale:
            parts.append(f"{name} = {_num(c)} m/s·{pivot}" if not c_pivot else f"{name} = {_num(c)} s·{pivot}")
    if with_psi:
        for c, name in zip(u[sl_psi], layout.labels[sl_psi], strict=True):
            if name != pivot and abs(c) > 1e-9 * scale:
                parts.append(f"{name} = {_num(c)}·{pivot}" if not c_pivot else f"{name} = {_num(c * g)}·{pivot}/g")
    for i, c in enumerate(bias_n):
        if abs(c) / g > 1e-9 * scale:
            if c_pivot:
                txt, sym = _ratio(c, pivot)
                parts.append(f"∇_{NED[i]} = {txt} (∇ resolved {where[i]})")
                partners.append((abs(c), f"∇_{NED[i]}", sym, c))
            else:
                txt, sym = _coef(c, [("g", g)], "g", g)
                parts.append(f"∇_{NED[i]} = {txt}·{pivot} (∇ resolved {where[i]})")
                partners.append((abs(c) / g, f"∇_{NED[i]}", sym, c))
    for i, c in enumerate(drift_n):
        if abs(c) / OMEGA_IE > 1e-9 * scale:
            if c_pivot:
                parts.append(f"ε_{NED[i]} = {_num(c * g / OMEGA_IE)} Ω_ie/g·{pivot} (ε resolved {where[i]})")
                continue
            txt, sym = _coef(c, [("Ω_N", Wn), ("Ω_D", Wd)], "Ω_ie", OMEGA_IE)
            extra = "" if sym is None else f" = {_num(c / OMEGA_IE)} Ω_ie·{pivot}"
            parts.append(f"ε_{NED[i]} = {txt}·{pivot}{extra} (ε resolved {where[i]})")
            partners.append((abs(c) / OMEGA_IE, f"ε_{NED[i]}", sym, c))
    for i, c in enumerate(c_n):
        name = f"c_{NED[i]}"
        if name == pivot or abs(c) / g <= 1e-9 * scale:
            continue
        if c_pivot:
            txt, sym = _ratio(c, pivot)
            parts.append(f"{name} = {txt}")
            partners.append((abs(c), name, sym, c))
        else:
            txt, sym = _coef(c, [("g", g)], "g", g)
            parts.append(f"{name} = {txt}·{pivot}")
            partners.append((abs(c) / g, name, sym, c))
    if gm:
        split = []
        for grp in (ACCEL_INSTABILITY, GYRO_INSTABILITY):
            for c, name in zip(u[layout.slice(grp)], layout.group(grp.name).labels, strict=True):
                if name != pivot and abs(c) > 1e-6 * np.max(np.abs(u)):
                    split.append(f"{name} = {_num(c)}·{pivot}")
        if split:
            parts.append(", ".join(split) + " (the turn-on bias and the instability enter alike: only the "
                         "instability's decay over τ_c tells them apart)")
    relation = ""
    if partners:
        _, name, sym, c = max(partners, key=lambda p: p[0])
        if sym is not None:
            sign = "−" if sym.startswith("−") else ""
            base = sym.lstrip("−")
            relation = f"{pivot} = {sign}{name}" + ("" if base == "1" else f"/{base}")
            if base == "Ω_N":
                relation += f" = {sign}{name}/(Ω cos λ)"
    words = f"{pivot} together with " + ", ".join(parts) if parts else f"{pivot} alone"
    return words, relation, bias_n, drift_n


def _ratio(value: float, pivot: str) -> tuple[str, str | None]:
    """Text of a dimensionless coefficient of a c pivot: ``−c_N`` if it is ±1, else ``+0.5·c_N``."""
    if abs(abs(value) - 1.0) <= 1e-6:
        return ("+" if value > 0 else "−") + pivot, ("1" if value > 0 else "−1")
    return f"{_num(value)}·{pivot}", None


def _canonical(N_si: np.ndarray, plan: Plan, C: np.ndarray) -> list[tuple[np.ndarray, str, np.ndarray | None]]:
    """Rotate the SI null basis (n, d) to a readable form: (vector, pivot, axis or None)."""
    d = N_si.shape[1]
    if d == 0:
        return []
    layout = plan.layout
    n = layout.n
    sl_psi = layout.slice(MISALIGNMENT)
    psi_labels = layout.labels[sl_psi]
    g = plan.gravity_mps2
    phys = np.ones(n)
    phys[layout.slice("accel_bias")], phys[layout.slice("gyro_drift")] = 1.0 / g, 1.0 / OMEGA_IE
    if layout.has(SECOND_ORDER):
        phys[layout.slice(SECOND_ORDER)] = 1.0 / g
    Z = N_si * phys[:, None]                      # ∇, c in g, ε in Ω_ie: comparable to ψ in rad
    Psi = Z[sl_psi]
    r = np.linalg.matrix_rank(Psi, tol=1e-8 * np.linalg.norm(Z, 2))
    if r == d == 3:
        B = N_si @ np.linalg.inv(N_si[sl_psi])
        return [(B[:, i], psi_labels[i], None) for i in range(3)]
    if r == d:
        return _rotations(N_si, sl_psi)
    # generic (directions with ψ = 0, e.g. c against ∇): reduced row echelon form of the basis,
    # preferring ψ, then c, ∇, ε, ΔV pivots
    first = [MISALIGNMENT.name, SECOND_ORDER.name]
    groups = [gr for gr in first if layout.has(gr)] + [gr.name for gr in layout.groups
                                                        if gr.name not in first and gr is not VELOCITY]
    order = [i for gr in groups for i in range(n)[layout.slice(gr)]] + list(range(n)[layout.slice(VELOCITY)])
    M = Z.T.copy()
    pivots = []
    row = 0
    for col in order:
        if row == d:
            break
        j = row + int(np.argmax(np.abs(M[row:, col])))
        if abs(M[j, col]) < 1e-8 * np.abs(M).max():
            continue
        M[[row, j]] = M[[j, row]]
        M[row] /= M[row, col]
        for i in range(d):
            if i != row:
                M[i] -= M[i, col] * M[row]
        pivots.append(col)
        row += 1
    B = (M / phys[None, :]).T
    out = [(B[:, i] / B[pivots[i], i], layout.labels[pivots[i]], None) for i in range(len(pivots))]
    k = sum(1 for p in pivots if p in range(n)[sl_psi])
    if 0 < k < 3:
        # the ψ-pivot vectors are zero in every other pivot: rotate them among themselves to unit rotations
        out = _rotations(np.array([b for b, _, _ in out[:k]]).T, sl_psi) + out[k:]
    return out


def _rotations(N_si: np.ndarray, sl_psi: slice) -> list[tuple[np.ndarray, str, np.ndarray]]:
    """A basis (n, d) whose ψ parts are independent, rotated so that each vector is a unit rotation
    about an axis (ψ parts orthonormal)."""
    Psi = N_si[sl_psi]
    w, V = np.linalg.eigh(Psi.T @ Psi)
    B = N_si @ (V / np.sqrt(w)) @ V.T
    out = []
    for i in range(N_si.shape[1]):
        b = B[:, i]
        axis = b[sl_psi] / np.linalg.norm(b[sl_psi])
        k = int(np.argmax(np.abs(axis)))
        if axis[k] < 0:
            b, axis = -b, -axis
        out.append((b / np.linalg.norm(b[sl_psi]), "ψ_rot", axis))
    return out


# ------------------------------------------------------------------------------------------ analysis

@dataclass
class StateRow:
    name: str
    null_weight: float
    observable: bool
    sigma0: float
    sigmaT: float
    ratio: float
    p0_main: str              #: the other state whose P(0) contributes most to σ(T)² ("" if none)
    p0_main_share: float
    p0_self_share: float


@dataclass
class Case:
    """One configuration: a measurement set and one or several attitudes."""

    label: str
    attitudes: list[tuple[float, float, float]]
    rank: RankTest
    null: list[NullVector]
    states: list[StateRow]
    horizon_s: float
    som_condition: float | None = None     #: max ‖F̃_j Ñ_j‖/‖F̃_j‖ (multi-position)
    tom_rank: int | None = None
    layout: StateLayout = LAYOUT           #: the states analysed (the plan's)

    def to_dict(self) -> dict:
        d = {
            "label": self.label,
            "attitudes_deg": [dict(zip(("roll", "pitch", "yaw"), a, strict=True)) for a in self.attitudes],
            "rank": self.rank.rank,
            "n_states": self.layout.n,
            "singular_values_scaled": self.rank.singular_values.tolist(),
            "singular_values_relative": self.rank.relative.tolist(),
            "gap_ratio": None if math.isnan(self.rank.gap_ratio) else self.rank.gap_ratio,
            "rel_floor": self.rank.rel_floor,
            "unobservable_basis": [{
                "pivot": v.pivot, "words": v.words, "relation": v.relation,
                "vector_si": dict(zip(self.layout.names, v.si.tolist(), strict=True)),
                **({"vector_per_arcmin_engineer_units": dict(zip(self.layout.names, v.per_arcmin().tolist(),
                                                                 strict=True))} if v.angle_pivot else
                   {"pivot_unit": v.pivot_group.display_unit,
                    "vector_per_pivot_unit_engineer_units": dict(zip(self.layout.names, v.per_pivot_unit().tolist(),
                                                                     strict=True))}),
                "bias_ned_mps2": v.bias_ned.tolist(), "drift_ned_rps": v.drift_ned.tolist(),
                "axis_ned": None if v.axis is None else v.axis.tolist(),
                "relative_residual": v.residual,
            } for v in self.null],
            "states": [s.__dict__ for s in self.states],
            "horizon_s": self.horizon_s,
        }
        if self.som_condition is not None:
            d["som_condition_null_in_null_F"] = self.som_condition
            d["tom_rank"] = self.tom_rank
        return d


@dataclass
class Report:
    name: str
    tau_s: float
    cases: list[Case] = field(default_factory=list)
    multi: Case | None = None
    positions_default: bool = False
    field_ned_nT: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {
            "scenario": self.name,
            "pair": "continuous (F, H), linearised at the true attitude",
            "scaling": "columns by P(0) sigma, rows of H S to unit norm, block k by tau^k/k!",
            "tau_s": self.tau_s,
            "cases": [c.to_dict() for c in self.cases],
            "multi_position": None if self.multi is None else self.multi.to_dict(),
            "multi_position_default": self.positions_default,
            "mag_field_ned_nT": None if self.field_ned_nT is None else self.field_ned_nT.tolist(),
            "notes": self.notes,
        }

    @property
    def notes(self) -> list[str]:
        """What the rank test cannot say by itself (the magnetometer's error states)."""
        lay = self.cases[0].layout if self.cases else None
        out = []
        if lay is not None and lay.has(HARD_IRON):
            out.append("hard iron h (with the soft iron's constant S m_b at rest): unobservable on a still base — "
                       "the magnetometer sees D_t^b h + m × ψ + (e_D × m) δD, and D_t^b alone spans every direction; "
                       "what σ(T) gains comes from the other states' prior, not from the data. The multi-position "
                       "rows keep h's columns at the scenario attitude (hard iron on a turning body is not modelled)")
        if lay is not None and lay.has(DECLINATION):
            out.append("declination error δD: the magnetometer sees ψ_D − δD only; the Earth rate (gyrocompassing) "
                       "observes ψ_D and with it δD, no better than ε_E/(Ω cos λ)")
        return out


def _C(att) -> np.ndarray:
    return C_ned_from_body_euler(att.roll_deg * units.DEG, att.pitch_deg * units.DEG, att.yaw_deg * units.DEG)


def _positions(scenario: Scenario) -> tuple[list, bool]:
    """The multi-position attitudes: ``observability.positions``, else the motion profile's held
    attitudes, else a sway's extremes about its mean, else the attitude and the same +90° in yaw."""
    pos = list(scenario.observability.positions)
    if pos:
        return pos, False
    if scenario.motion.kind == "positions" and len(scenario.motion.positions) > 1:
        return list(scenario.motion.positions), False
    a = scenario.attitude
    sw = scenario.motion.sway
    axes = ("roll_deg", "pitch_deg", "yaw_deg")
    amps = {} if sw is None else {k: getattr(sw, f"{k[:-4]}_amplitude_deg") for k in axes}
    if any(amps.values()):      # a sway's extremes one axis at a time: what the rocking can separate
        return [a] + [Attitude(**{**a.model_dump(), k: getattr(a, k) + v}) for k, v in amps.items() if v], False
    yaw = a.yaw_deg + 90.0
    yaw = yaw - 360.0 if yaw > 180.0 else yaw
    return [a, Attitude(roll_deg=a.roll_deg, pitch_deg=a.pitch_deg, yaw_deg=yaw)], True


def _with_centre(F: np.ndarray, plan: Plan) -> np.ndarray:
    """F with the centre oscillators' blocks (:func:`insalign.physics.centre_motion.oscillator_matrix`;
    decoupled from the other states, which they reach only through H)."""
    osc = plan.centre_oscillators
    if not osc:
        return F
    lay = plan.layout
    Fk = oscillator_matrix(osc["centre_rate_rps"], osc["centre_damping"])
    for k in lay.centre_axes:
        sl = lay.slice(CENTRE_GROUPS[k])
        F[sl, sl] = Fk[k]
    return F


def _scaled_blocks(F: np.ndarray, H: np.ndarray, sigma: np.ndarray, tau: float, plan: Plan) -> np.ndarray:
    """The scaled observability matrix; with centre oscillators block diagonal — the other states
    at τ, the oscillators at their own time scale ``1/ω_min``. F is block diagonal in the two groups
    and their spectra are disjoint (0, ±jΩ, −1/τ_GM against −ζω ± jω_d), so the unobservable
    subspace is the direct sum of the two blocks' (the PBH test per eigenvalue) and the rank is
    the sum; one Krylov weighting for both buried the oscillators' quadrature states, whose
    blocks grow as (ωτ)^k/k! (≈ 1e30 at 600 s), under the rounding of the others (they were
    reported unobservable; ``H F`` sees them: ``v̇_c = −2ζω v_c − ω v_q``)."""
    lay = plan.layout
    if not lay.centre_axes:
        return scaled_observability_matrix(F, H, sigma, tau)
    osc = np.concatenate([np.arange(lay.n)[lay.slice(CENTRE_GROUPS[k])] for k in lay.centre_axes])
    rest = np.setdiff1d(np.arange(lay.n), osc)
    assert not np.any(F[np.ix_(rest, osc)]) and not np.any(F[np.ix_(osc, rest)])
    Ho = H[:, osc]
    seen = np.any(Ho != 0, axis=1)                                 # rows that see the centre (velocity)
    w_min = float(np.min(plan.centre_oscillators["centre_rate_rps"][list(lay.centre_axes)]))
    Oa = scaled_observability_matrix(F[np.ix_(rest, rest)], H[:, rest], sigma[rest], tau)
    Ob = scaled_observability_matrix(F[np.ix_(osc, osc)], Ho[seen], sigma[osc], 1.0 / w_min)
    O = np.zeros((Oa.shape[0] + Ob.shape[0], lay.n))
    O[:Oa.shape[0], rest], O[Oa.shape[0]:, osc] = Oa, Ob
    return O


def horizon_steps(scenario: Scenario, plan: Plan) -> tuple[float, int]:
    h = scenario.observability.horizon_s or scenario.duration_s
    return h, max(1, int(round(h / plan.step_dt_s)))


def tau_for(horizon_s: float) -> float:
    return float(min(max(horizon_s, TAU_MIN_S), TAU_MAX_S))


def analyse_case(plan: Plan, H: np.ndarray, Cs: list[np.ndarray], label: str,
                 attitudes: list[tuple[float, float, float]], horizon_s: float, n_h: int,
                 plan_for_riccati: Plan) -> Case:
    """Rank, null basis, per-state table for H and the attitude(s) Cs (one = single position).

    Every size, name and slice is the plan's layout's (12 states, or 15 with ``filter.second_order``).
    """
    layout = plan.layout
    n_x = layout.n
    sigma = plan.p0_sigma
    tau = tau_for(horizon_s)
    Fs = [_with_centre(system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, C, layout,
                                     bias_rate_rps=plan.bias_rate_rps), plan) for C in Cs]
    blocks = [_scaled_blocks(F, H, sigma, tau, plan) for F in Fs]
    O = np.vstack(blocks)
    test, Nt = svd_rank(O)
    s_max = test.singular_values[0]
    N_si = Nt * sigma[:, None]
    null = []
    for b, pivot, axis in _canonical(N_si, plan, Cs[0]):
        ut = b / sigma
        res = float(np.linalg.norm(O @ ut) / (s_max * np.linalg.norm(ut)))
        if axis is None:
            words, rel, bn, dn = describe(b, plan, Cs[0], pivot)
        else:
            words, _, bn, dn = describe(b, plan, Cs[0], "α", with_psi=False)
            ax = ", ".join(_num(x) if abs(x) > 1e-12 else "0" for x in axis)
            words = f"rotation α about the NED axis ({ax})" + words.removeprefix("α")
            c_part = b[layout.slice(SECOND_ORDER)] if layout.has(SECOND_ORDER) else np.zeros(3)
            if np.max(np.abs(c_part)) <= 1e-9 * plan.gravity_mps2:
                combo = " ".join(f"{_num(x)}·u(ψ_{NED[i]})" for i, x in enumerate(axis))
                rel = f"ψ = α·axis; the vector is {combo} of the velocity-only basis"
            else:
                # c (NED) takes the place of ∇ (body) in cancelling the tilt: it does not turn with the body
                w = plan.earth_rate_ned_rps / np.linalg.norm(plan.earth_rate_ned_rps)
                ang = math.degrees(math.acos(min(1.0, abs(float(axis @ w)))))
                rel = (f"ψ = α·axis, axis ∠ Ω_ie = {ang:.2g}° (rotation about Earth's axis); its tilt in ΔV̇ is "
                       "cancelled by c, resolved in NED")
            if plan.mag_field_ned_nT is not None:
                m = plan.mag_field_ned_nT / np.linalg.norm(plan.mag_field_ned_nT)
                ang = math.degrees(math.acos(min(1.0, abs(float(axis @ m)))))
                rel = f"axis ∠ m_NED = {ang:.2g}° (rotation about the geomagnetic field); " + rel
        null.append(NullVector(b, pivot, words, rel, bn, dn, res, axis, layout))
    weights = np.linalg.norm(Nt, axis=1) if Nt.size else np.zeros(n_x)
    # degree of observability from the filter's Riccati recursion over the horizon
    n = len(Cs)
    seg = [n_h // n + (1 if j < n_h % n else 0) for j in range(n)]
    hist = riccati(plan_for_riccati, list(zip(Cs, seg, strict=True)), record_every=n_h, track_p0=True)
    s0, sT, share = hist.sigma_post[0], hist.sigma_post[-1], hist.p0_share
    rows = []
    names = layout.names
    for i in range(n_x):
        other = [(share[i, j], j) for j in range(n_x) if j != i]
        sh, j = max(other)
        rows.append(StateRow(names[i], float(weights[i]), bool(weights[i] < NULL_WEIGHT_TOL),
                             float(s0[i]), float(sT[i]), float(sT[i] / s0[i]),
                             names[j] if sh > 0.01 else "", float(sh), float(share[i, i])))
    case = Case(label, attitudes, test, null, rows, horizon_s, layout=layout)
    if n > 1:
        # Goshen-Meskin & Bar-Itzhack: rank SOM = rank TOM if null(O_j) ⊂ null(F_j) for all j
        S, Si = np.diag(sigma), np.diag(1.0 / sigma)
        worst = 0.0
        for F, Ob in zip(Fs, blocks, strict=True):
            _, Nj = svd_rank(Ob)
            Ft = Si @ F @ S
            if Nj.size:
                worst = max(worst, float(np.linalg.norm(Ft @ Nj, 2) / np.linalg.norm(Ft, 2)))
        case.som_condition = worst
        T = np.eye(n_x)
        rows_tom = []
        for F, Ob, m in zip(Fs, blocks, seg, strict=True):
            rows_tom.append(Ob @ T)
            T = Si @ expm(F * m * plan.step_dt_s) @ S @ T
        case.tom_rank = svd_rank(np.vstack(rows_tom))[0].rank
    return case


def analyse(scenario: Scenario) -> Report:
    """Observability report of a scenario (velocity only; plus the magnetometer when enabled)."""
    plan = make_plan(scenario)
    horizon, n_h = horizon_steps(scenario, plan)
    C_true = plan.C_body_from_ned.T
    a = scenario.attitude
    att = [(a.roll_deg, a.pitch_deg, a.yaw_deg)]
    rep = Report(scenario.name, tau_for(horizon), field_ned_nT=plan.mag_field_ned_nT)
    # velocity-only plan (same scenario with the magnetometer off) for the Riccati recursion
    plan_v = make_plan(scenario.model_copy(update={"magnetometer": scenario.magnetometer.model_copy(
        update={"enabled": False})})) if plan.magnetometer else plan
    if plan_v.layout != plan.layout:         # the magnetometer's error states: kept, without its rows
        plan_v = dataclasses.replace(plan, magnetometer=False)
    configs = [("velocity", plan_v)]
    if plan.magnetometer:
        configs.append(("velocity + magnetometer", plan))
    for label, p in configs:
        rep.cases.append(analyse_case(plan, Aiding.of(p.aiding_spec).H, [C_true], label,
                                      att, horizon, n_h, p))
    positions, default = _positions(scenario)
    label, p = configs[-1]
    rep.multi = analyse_case(plan, Aiding.of(p.aiding_spec).H, [_C(q) for q in positions],
                             f"{label}, {len(positions)} positions", [(q.roll_deg, q.pitch_deg, q.yaw_deg)
                                                                      for q in positions], horizon, n_h, p)
    rep.positions_default = default
    return rep


# ------------------------------------------------------------------------------------------ printing

def print_report(rep: Report) -> None:
    """Readable report: rank, singular values, unobservable basis, per-state table, multi-position."""
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{rep.name}[/]: continuous pair (F, H) linearised at the true attitude; states scaled by "
              f"P(0) σ, rows of H·S to unit norm, Krylov block k weighted τ^k/k! with τ = {rep.tau_s:g} s")
    for case in [*rep.cases, rep.multi]:
        t = case.rank
        gap = "none (full rank)" if math.isnan(t.gap_ratio) else f"{t.gap_ratio:.3g}"
        att = "; ".join(f"roll {r:g}° pitch {p:g}° yaw {y:g}°" for r, p, y in case.attitudes)
        con.print(f"\n[bold]{case.label}[/] ({att}): rank [bold]{t.rank}[/] of {case.layout.n}, gap s_r/s_r+1 = {gap}")
        if case is rep.multi and rep.positions_default:
            con.print("  (observability.positions not given: the scenario attitude and the same attitude +90° in yaw)")
        con.print("  singular values / s_max: " + " ".join(f"{v:.2e}" for v in t.relative))
        if case.som_condition is not None:
            con.print(f"  SOM condition null(O_j) ⊂ null(F_j): max ‖F̃ Ñ‖/‖F̃‖ = {case.som_condition:.1e}; "
                      f"TOM rank {case.tom_rank}")
        for k, v in enumerate(case.null, 1):
            con.print(f"  unobservable u{k}: {v.words}")
            if v.relation:
                con.print(f"      ⇒ {v.relation}   (‖Õu‖/(s_max‖u‖) = {v.residual:.1e})")
        lay = case.layout
        if case.null:
            per = "per 1 arcmin of the pivot"
            units_ = sorted({v.pivot_group.display_unit for v in case.null if not v.angle_pivot})
            if units_:
                per = "per 1 arcmin of an angle pivot, " + ", ".join(f"1 {u}" for u in units_) + " of the others"
            tab = Table(title=f"unobservable basis per state ({per})", title_justify="left")
            tab.add_column("state")
            for k, v in enumerate(case.null, 1):
                tab.add_column(f"u{k} ({v.pivot})", justify="right")
            tab.add_column("unit")
            vals = [v.per_arcmin() for v in case.null]
            for i in range(lay.n):
                tab.add_row(lay.labels[i], *[_num(x[i]) if abs(x[i]) > 1e-12 else "0" for x in vals],
                            lay.group_of(i).display_unit)
            text.print_table(tab, con)
        tab = Table(title=f"per state (degree of observability after {case.horizon_s:g} s of the filter)",
                    title_justify="left")
        for col in ("state", "obs.", "null wt", "σ(0)", "σ(T)", "σ(T)/σ(0)", "P(0) from", "unit"):
            tab.add_column(col, justify="left" if col in ("state", "obs.", "P(0) from") else "right")
        for i, s in enumerate(case.states):
            g = lay.group_of(i)
            unit, k = g.display_unit, g.display_factor
            src = f"{lay.labels[lay.index(s.p0_main)]} {100 * s.p0_main_share:.0f}%" if s.p0_main else ""
            tab.add_row(lay.labels[i], "yes" if s.observable else "no", f"{s.null_weight:.1g}",
                        f"{s.sigma0 * k:.3g}", f"{s.sigmaT * k:.3g}", f"{s.ratio:.3g}", src, unit)
        text.print_table(tab, con)
    for note in rep.notes:
        con.print(f"\n[bold]note[/]: {note}")
