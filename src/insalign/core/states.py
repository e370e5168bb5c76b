"""The error-state layout: the one owner of state names, groups, slices, units and labels.

Every array with a state axis (files, filters, plots, tables) uses the order of :data:`LAYOUT`::

    Δx = [ΔV_N, ΔV_E, ΔV_D | ψ_N, ψ_E, ψ_D | ∇_x, ∇_y, ∇_z | ε_x, ε_y, ε_z]

The first :data:`N_NAV` states (velocity error, misalignment; NED) are the navigation block whose
dynamics depend on the INS attitude; the rest are sensor errors (body axes) that the filter
models as random constants. Modules ask this one for sizes and slices instead of writing
numbers; a new block (second-order terms, Gauss–Markov biases, scale factors) is one more
:class:`StateGroup` in a layout built with :meth:`StateLayout.extended`.
"""

from __future__ import annotations

from dataclasses import dataclass

from insalign.core import units


@dataclass(frozen=True)
class StateGroup:
    """The components of one physical error, resolved in one frame: three for a vector (a bias
    per axis), one for a scalar (a declination error), or any other count (the six off-diagonal
    terms of a gyro triad's misalignment matrix)."""

    name: str                      #: key used in files, JSON and file names: ``accel_bias``
    title: str                     #: human title: ``accelerometer bias``
    symbol: str                    #: Unicode symbol for tables: ``∇``
    tex: str                       #: matplotlib mathtext symbol: ``\nabla``, braced if it has a subscript
    state_prefix: str              #: ``bias`` → state names ``bias_x`` …
    axes: tuple[str, ...]          #: component names: ``("N", "E", "D")``, ``("x", "y", "z")``, ``("",)`` for a scalar
    frame: str                     #: ``NED`` (computed navigation frame) or ``body``
    si_unit: str                   #: unit of the numbers in every array: ``m/s^2``
    display_unit: str              #: unit shown to engineers: ``mg``
    display_factor: float          #: SI × factor = display value

    @property
    def size(self) -> int:
        """Number of states (components) of the group."""
        return len(self.axes)

    @property
    def names(self) -> tuple[str, ...]:
        """State names: ``bias_x`` …; a scalar group's (one unnamed axis) is its prefix."""
        return tuple(f"{self.state_prefix}_{a}" if a else self.state_prefix for a in self.axes)

    @property
    def labels(self) -> tuple[str, ...]:
        """Unicode labels of the components: ``∇_x`` …"""
        return tuple(f"{self.symbol}_{a}" if a else self.symbol for a in self.axes)

    @property
    def tex_labels(self) -> tuple[str, ...]:
        return tuple(f"${self.tex}_{{{a}}}$" if a else f"${self.tex}$" for a in self.axes)


VELOCITY = StateGroup("velocity", "velocity error", "ΔV", r"\Delta V", "dV", ("N", "E", "D"), "NED",
                      "m/s", "m/s", 1.0)
MISALIGNMENT = StateGroup("misalignment", "misalignment", "ψ", r"\psi", "psi", ("N", "E", "D"), "NED",
                          "rad", "arcmin", 1.0 / units.ARCMIN)
ACCEL_BIAS = StateGroup("accel_bias", "accelerometer bias", "∇", r"\nabla", "bias", ("x", "y", "z"), "body",
                        "m/s^2", "mg", 1.0 / units.MILLI_G)
GYRO_DRIFT = StateGroup("gyro_drift", "gyro drift", "ε", r"\varepsilon", "drift", ("x", "y", "z"), "body",
                        "rad/s", "deg/h", 1.0 / units.DEG_PER_HOUR)
#: The second-order specific-force term ``c = ½[Ψ×]²(−g_NED)`` (``filter.second_order``): NED,
#: entering ``ΔV̇`` directly, modelled as a random constant (see :mod:`insalign.physics.error_model`).
SECOND_ORDER = StateGroup("second_order", "second-order specific force", "c", "c", "c", ("N", "E", "D"), "NED",
                          "m/s^2", "µg", 1.0 / units.MICRO_G)
#: Scale-factor errors (``filter.estimate_scale_factors``): sensed = (1 + s) ⊙ true + bias, body
#: axes, random constants; observable once the specific force / rate changes direction in the body.
ACCEL_SCALE = StateGroup("accel_scale", "accelerometer scale factor", "s_a", r"{s_a}", "sfa", ("x", "y", "z"),
                         "body", "1", "ppm", 1e6)
GYRO_SCALE = StateGroup("gyro_scale", "gyro scale factor", "s_g", r"{s_g}", "sfg", ("x", "y", "z"),
                        "body", "1", "ppm", 1e6)
#: Bias instability beside the turn-on bias (``filter.bias_model: turn_on_plus_instability``): a
#: first-order Gauss–Markov state per axis (body), ``ḃ = −b/τ_c + w``, while ∇ and ε hold the
#: turn-on bias as random constants. Both enter ΔV̇ (ψ̇) through the same ``D`` (``−D``); only the
#: decay tells them apart (:mod:`insalign.engine.observability`).
ACCEL_INSTABILITY = StateGroup("accel_instability", "accelerometer bias instability", "∇ᴳᴹ", r"{\nabla^{GM}}",
                               "bias_gm", ("x", "y", "z"), "body", "m/s^2", "mg", 1.0 / units.MILLI_G)
GYRO_INSTABILITY = StateGroup("gyro_instability", "gyro bias instability", "εᴳᴹ", r"{\varepsilon^{GM}}",
                              "drift_gm", ("x", "y", "z"), "body", "rad/s", "deg/h", 1.0 / units.DEG_PER_HOUR)
#: Axis misalignments (``filter.estimate_misalignment``), the off-diagonal terms of the sensor
#: models ``ω̃ = (I + M_g) ω + b_g``, ``f̃ = (I + M_a) f + b_a + k₂ ⊙ f²`` (docs/imu-model.md, the one
#: convention): component ``ij`` is M[i, j], sensor i's sensitivity to axis j (1, shown as the small
#: angle in arcsec). The body frame is the accelerometer triad's, so M_a is lower-triangular (3
#: terms) and M_g full (6). The component order is the calibration file's
#: (:mod:`insalign.physics.calibration`); ``misalignment_pairs`` gives each one's (i, j).
GYRO_MISALIGNMENT = StateGroup("gyro_misalignment", "gyro axis misalignment", "m_g", r"{m_g}", "mis_g",
                               ("xy", "xz", "yx", "yz", "zx", "zy"), "body", "1", "arcsec", 1.0 / units.ARCSEC)
ACCEL_MISALIGNMENT = StateGroup("accel_misalignment", "accelerometer axis misalignment", "m_a", r"{m_a}", "mis_a",
                                ("yx", "zx", "zy"), "body", "1", "arcsec", 1.0 / units.ARCSEC)
#: The accelerometers' second-order (g²) coefficient k₂ (``filter.estimate_k2``): f̃_i gains k₂_i f_i²;
#: SI 1/(m/s²) (k₂ f² in m/s²), shown in µg/g².
ACCEL_K2 = StateGroup("accel_k2", "accelerometer g² sensitivity", "k₂", r"{k_2}", "k2a", ("x", "y", "z"), "body",
                      "s^2/m", "µg/g^2", units.STANDARD_GRAVITY / 1e-6)
#: The declination error of the field model (``magnetometer.model_errors: realistic``): the true
#: field is the model's rotated about the down axis by δD, a random constant per run (no process
#: noise); the magnetometer sees ψ_D − δD, the gyrocompass ψ_D (:mod:`insalign.physics.measurements`).
DECLINATION = StateGroup("declination", "field-model declination error", "δD", r"\delta D", "declination", ("",),
                         "NED", "rad", "deg", 1.0 / units.DEG)
#: The magnetometer's hard iron, body axes, nT — on a still base with the soft iron's constant
#: S m_b in it (the same constant body vector); a random constant, unobservable on a still base.
HARD_IRON = StateGroup("hard_iron", "magnetometer hard iron", "h", "h", "hard_iron", ("x", "y", "z"), "body",
                       "nT", "nT", 1.0)
#: The centre of rotation's velocity on a swaying base (``motion.centre_model: oscillator``), one
#: group per level axis that moves (surge, sway, heave: forward, right, down at the mean heading):
#: an oscillator ``[v_c, v_q] = [ḋ, ω d]`` at the sway's ω (d the centre's displacement; undamped,
#: ``v_c = a ω cos(ω τ + φ)``, ``v_q = a ω sin(ω τ + φ)``; lightly damped and driven by white noise
#: with ``motion.sway.linear_damping_ratio`` > 0: :func:`insalign.physics.centre_motion.oscillator_step`).
CENTRE_SURGE = StateGroup("centre_surge", "centre surge velocity", "v_cx", "{v_{cx}}", "vc_surge", ("i", "q"),
                          "level", "m/s", "m/s", 1.0)
CENTRE_SWAY = StateGroup("centre_sway", "centre sway velocity", "v_cy", "{v_{cy}}", "vc_sway", ("i", "q"),
                         "level", "m/s", "m/s", 1.0)
CENTRE_HEAVE = StateGroup("centre_heave", "centre heave velocity", "v_cz", "{v_{cz}}", "vc_heave", ("i", "q"),
                          "level", "m/s", "m/s", 1.0)
#: The three, in level-axis order (index = the axis of ``linear_amplitude_m``).
CENTRE_GROUPS = (CENTRE_SURGE, CENTRE_SWAY, CENTRE_HEAVE)
#: Every group a layout can hold, by name (how a file's layout is rebuilt from its group names).
GROUPS = {g.name: g for g in (VELOCITY, MISALIGNMENT, ACCEL_BIAS, GYRO_DRIFT, SECOND_ORDER, ACCEL_SCALE,
                              GYRO_SCALE, ACCEL_INSTABILITY, GYRO_INSTABILITY, GYRO_MISALIGNMENT,
                              ACCEL_MISALIGNMENT, ACCEL_K2, DECLINATION, HARD_IRON, *CENTRE_GROUPS)}
#: The magnetometer's error groups (no IMU error: the EKF never feeds them back), in layout order.
MAGNETOMETER_GROUPS = (DECLINATION, HARD_IRON)
#: The groups the EKF feeds back into the INS's sensor compensation at a reset (the calibration),
#: in this order: the random-constant sensor errors. The second-order terms are no sensor error and
#: the instability states keep their estimate (it decays with the model, as a fed-back decaying
#: compensation would: in the linear model the two are the same filter). New groups are appended.
CALIBRATION_GROUPS = (ACCEL_BIAS, GYRO_DRIFT, ACCEL_SCALE, GYRO_SCALE, GYRO_MISALIGNMENT, ACCEL_MISALIGNMENT,
                      ACCEL_K2)


def misalignment_pairs(group: StateGroup) -> tuple[tuple[int, int], ...]:
    """(i, j) of M[i, j] for each component of a misalignment group (``"xy"`` → (0, 1))."""
    return tuple(("xyz".index(a[0]), "xyz".index(a[1])) for a in group.axes)


def calibration_pairs() -> tuple[tuple[int, int], ...]:
    """(row, column) in the IMU's 6-channel order ``[gyro | accel]`` of each misalignment term
    ``[M_g xy, xz, yx, yz, zx, zy | M_a yx, zx, zy]`` (the order of the IMU spec's 9 misalignments)."""
    return (misalignment_pairs(GYRO_MISALIGNMENT)
            + tuple((3 + i, 3 + j) for i, j in misalignment_pairs(ACCEL_MISALIGNMENT)))


@dataclass(frozen=True)
class StateLayout:
    """An ordered set of state groups and everything derived from it."""

    groups: tuple[StateGroup, ...]

    @property
    def n(self) -> int:
        """Number of states."""
        return sum(g.size for g in self.groups)

    @property
    def starts(self) -> tuple[int, ...]:
        """First state index of each group, in order."""
        out, k = [], 0
        for g in self.groups:
            out.append(k)
            k += g.size
        return tuple(out)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for g in self.groups for name in g.names)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(lab for g in self.groups for lab in g.labels)

    @property
    def tex_labels(self) -> tuple[str, ...]:
        return tuple(lab for g in self.groups for lab in g.tex_labels)

    def slice(self, group: str | StateGroup) -> slice:
        """Slice of a group's states in the state vector."""
        name = group if isinstance(group, str) else group.name
        for start, g in zip(self.starts, self.groups, strict=True):
            if g.name == name:
                return slice(start, start + g.size)
        raise KeyError(f"no state group {name!r} in this layout")

    def group(self, name: str) -> StateGroup:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"no state group {name!r} in this layout")

    def group_of(self, state: int | str) -> StateGroup:
        """The group a state (index or name) belongs to."""
        i = self.names.index(state) if isinstance(state, str) else int(state)
        if not 0 <= i < self.n:
            raise IndexError(state)
        return next(g for start, g in zip(self.starts, self.groups, strict=True) if start <= i < start + g.size)

    def index(self, name: str) -> int:
        return self.names.index(name)

    @property
    def slices(self) -> tuple[tuple[str, slice], ...]:
        """``(group name, slice)`` pairs in order."""
        return tuple((g.name, self.slice(g)) for g in self.groups)

    def display_factors(self):
        """SI → display factor of every state, (n,) array."""
        import numpy as np

        return np.repeat([g.display_factor for g in self.groups], [g.size for g in self.groups])

    def has(self, group: str | StateGroup) -> bool:
        name = group if isinstance(group, str) else group.name
        return any(g.name == name for g in self.groups)

    @property
    def group_names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.groups)

    @property
    def calibration_groups(self) -> tuple[StateGroup, ...]:
        """The layout's groups the EKF feeds back (:data:`CALIBRATION_GROUPS`), in that order."""
        return tuple(g for g in CALIBRATION_GROUPS if self.has(g))

    @property
    def calibration_states(self) -> tuple[int, ...]:
        """State index of each component of the EKF's accumulated calibration ``[Σ∇̂ | Σε̂ (| Σŝ_a | Σŝ_g)]``."""
        return tuple(i for g in self.calibration_groups for i in range(self.n)[self.slice(g)])

    @property
    def n_calibration(self) -> int:
        """Length of the EKF's calibration vector: 6, 12 with the scale factors, + 6, 3, 3 with the
        gyro and accelerometer misalignments and k₂."""
        return sum(g.size for g in self.calibration_groups)

    def calibration_start(self, group: StateGroup) -> int:
        """First index of a group's components in the EKF's calibration vector; −1: not in it."""
        k = 0
        for g in self.calibration_groups:
            if g.name == group.name:
                return k
            k += g.size
        return -1

    @property
    def centre_axes(self) -> tuple[int, ...]:
        """The level axes (0 surge, 1 sway, 2 heave) whose centre-velocity oscillator is in the layout."""
        return tuple(k for k, g in enumerate(CENTRE_GROUPS) if self.has(g))

    @property
    def gauss_markov(self) -> slice:
        """The six states ``[accel x, y, z | gyro x, y, z]`` a Gauss–Markov bias model decays: the
        instability states (``turn_on_plus_instability``) when the layout has them, else ∇, ε
        (``gauss_markov`` makes them decay themselves)."""
        start = self.slice(ACCEL_INSTABILITY).start if self.has(ACCEL_INSTABILITY) else N_NAV
        return slice(start, start + 6)

    def extended(self, *groups: StateGroup) -> StateLayout:
        """This layout with further groups appended (their states follow the existing ones)."""
        taken = {g.name for g in self.groups}
        clash = [g.name for g in groups if g.name in taken]
        if clash:
            raise ValueError(f"state groups already in the layout: {clash}")
        return StateLayout(self.groups + tuple(groups))


#: The 12-state error model of the stationary INS (assignment).
LAYOUT = StateLayout((VELOCITY, MISALIGNMENT, ACCEL_BIAS, GYRO_DRIFT))


def layout_named(group_names) -> StateLayout:
    """The layout of these groups in this order (e.g. a results file's ``state_groups``)."""
    try:
        return StateLayout(tuple(GROUPS[str(n)] for n in group_names))
    except KeyError as e:
        raise KeyError(f"unknown state group {e.args[0]!r} (known: {', '.join(GROUPS)})") from None


def layout_for(second_order: bool = False, scale_factors: bool = False, instability: bool = False,
               misalignment: bool = False, k2: bool = False, declination: bool = False,
               hard_iron: bool = False, centre_axes=()) -> StateLayout:
    """The filter's layout: the 12 assignment states, plus ``c`` with ``filter.second_order``, plus
    the accelerometer and gyro scale factors with ``filter.estimate_scale_factors``, plus the
    bias-instability states with ``filter.bias_model: turn_on_plus_instability``, plus the gyro and
    accelerometer misalignments with ``filter.estimate_misalignment`` and k₂ with ``filter.estimate_k2``,
    then the magnetometer's: δD when its σ > 0, the hard iron with ``magnetometer.estimate_hard_iron``,
    then a centre-velocity oscillator per level axis in ``centre_axes`` (0 surge, 1 sway, 2 heave)."""
    extra = (((SECOND_ORDER,) if second_order else ()) + ((ACCEL_SCALE, GYRO_SCALE) if scale_factors else ())
             + ((ACCEL_INSTABILITY, GYRO_INSTABILITY) if instability else ())
             + ((GYRO_MISALIGNMENT, ACCEL_MISALIGNMENT) if misalignment else ()) + ((ACCEL_K2,) if k2 else ())
             + ((DECLINATION,) if declination else ()) + ((HARD_IRON,) if hard_iron else ())
             + tuple(CENTRE_GROUPS[k] for k in sorted(centre_axes)))
    return LAYOUT.extended(*extra) if extra else LAYOUT


def layout_from_names(state_names) -> StateLayout:
    """The layout whose state names are these (a results file's ``state_names``)."""
    names = tuple(n.decode() if isinstance(n, bytes) else str(n) for n in state_names)
    groups, i = [], 0
    while i < len(names):      # state names are unique across groups: the group is the one that matches here
        g = next((g for g in GROUPS.values() if names[i:i + g.size] == g.names), None)
        if g is None:
            raise KeyError(f"state names {names} are not a sequence of known state groups")
        groups.append(g)
        i += g.size
    return StateLayout(tuple(groups))

#: The 12-state core (every layout starts with it; a layout's own size N reaches the kernels as a
#: ``numba.literally`` argument, :class:`insalign.filter.loop.Variant`).
N_STATES = LAYOUT.n
#: Navigation block [ΔV, ψ]: its transition depends on the INS attitude (Φ_A, Γ B(D)).
N_NAV = 6
#: Slices of the 12-state layout (the first 12 states of every layout: later groups are appended).
V, PSI, BIAS, DRIFT = (LAYOUT.slice(g) for g in LAYOUT.groups)
NAV = slice(0, N_NAV)
SENSOR = slice(N_NAV, N_STATES)
STATE_NAMES = LAYOUT.names
#: The two orders of sensor 6-vectors, named once: IMU samples, spec values and scale factors are
#: ``[gyro | accel]`` (what an IMU outputs); states and the EKF calibration are ``[accel | gyro]``
#: (∇ before ε, the state order). Slice with these, never with bare 0:3 / 3:6.
IMU_GYRO, IMU_ACCEL = slice(0, 3), slice(3, 6)
CAL_BIAS, CAL_DRIFT = slice(0, 3), slice(3, 6)
#: … and, with the scale-factor states, the EKF calibration's scale factors (after ∇, ε: the order of
#: :data:`CALIBRATION_GROUPS`; the misalignments and k₂ follow, :meth:`StateLayout.calibration_start`).
CAL_ACCEL_SCALE, CAL_GYRO_SCALE = slice(6, 9), slice(9, 12)
