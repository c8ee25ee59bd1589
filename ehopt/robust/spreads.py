"""Uncertainty as data: relative spreads of the true plant's parameters.

A :class:`Spread` says how far one :class:`~ehopt.params.PlantParams` field of the *true* plant
may stray from the nominal value the controller keeps: ``value = nominal (1 + s z)`` with
``z ~ U(-1, 1)`` (``uniform``: s is the relative half-width) or ``z ~ N(0, 1)`` truncated at
+-3 (``normal``: s is the relative standard deviation). A :class:`SpreadSet` is one spread per
parameter, read from the command line (``--spread S``: the same S on every default parameter) or a
TOML file (``--spread-file``)::

    [spread]
    distribution = "uniform"          # default of the entries below
    valve_gain = 0.2                  # a number: relative spread with the default distribution
    leakage = { relative = 0.3, distribution = "normal" }

Sample ``i`` of seed ``k`` draws from its own generator ``SeedSequence([k, i])``, so a sample's
plant depends only on (seed, index), never on how the samples are split into batches or workers.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..params import PlantParams
from ..records import read_toml
from ..rig.params import RigParams

__all__ = [
    "RIG_PARAMETERS",
    "Spread",
    "SpreadSet",
    "DEFAULT_PARAMETERS",
    "ALIASES",
    "DISTRIBUTIONS",
    "sample_generator",
    "NORMAL_TRUNCATION",
]

DISTRIBUTIONS = ("uniform", "normal")
NORMAL_TRUNCATION = 3.0
"""Normal draws are clipped to +-3 standard deviations, so a sampled plant stays physical."""

ALIASES = {
    "valve_gain": "spool_gain",
    "damping": "viscous_damping",
    "friction": "friction_amplitude",
}
"""Names a user may write for fields: the valve gain k_u is proportional to ``spool_gain``."""

DEFAULT_PARAMETERS = (
    "bulk_modulus",
    "leakage",
    "mass",
    "viscous_damping",
    "friction_amplitude",
    "spool_gain",
    "supply_pressure",
)
"""Parameters ``--spread S`` varies: bulk modulus, leakage, mass, damping, friction, valve gain
(through the spool gain k_i, to which k_u is proportional) and supply pressure."""


RIG_PARAMETERS = ("valve_bandwidth", "valve_damping", "noise_position", "noise_pressure",
                  "noise_bandwidth")
"""Rig fields a spread may vary (the numeric, non-structural ones; see :mod:`ehopt.rig`)."""


def _field_name(name: str) -> str:
    field = ALIASES.get(name, name) if isinstance(name, str) else name
    if field not in PlantParams.names() and field not in RIG_PARAMETERS:
        valid = ", ".join([*PlantParams.names(), *ALIASES, *RIG_PARAMETERS])
        raise InputError(f"spread.{name}", name, f"a plant or rig parameter: one of {valid}")
    return field


def _order(parameter: str) -> int:
    names = PlantParams.names()
    return names.index(parameter) if parameter in names else len(names) + RIG_PARAMETERS.index(
        parameter)


@dataclass(frozen=True)
class Spread:
    """Relative spread of one true-plant parameter.

    Attributes
    ----------
    parameter : str
        :class:`PlantParams` field name, or a rig field of :data:`RIG_PARAMETERS` (which varies
        the ``[rig]`` table of the run: valve bandwidth and damping, noise levels).
    relative : float
        Relative half-width (uniform) or standard deviation (normal) [-], in [0, 1).
    distribution : str
        ``"uniform"`` or ``"normal"``.
    """

    parameter: str
    relative: float
    distribution: str = "uniform"

    def __post_init__(self):
        object.__setattr__(self, "parameter", _field_name(self.parameter))
        label = f"spread.{self.parameter}"
        r = self.relative
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r):
            raise InputError(f"{label}.relative", r, "a relative spread in [0, 1) [-]")
        reach = r * (NORMAL_TRUNCATION if self.distribution == "normal" else 1.0)
        if r < 0 or reach >= 1:
            raise InputError(
                f"{label}.relative", r,
                "a relative spread in [0, 1) [-] (normal: below 1/3, truncated at 3 sigma)",
            )
        object.__setattr__(self, "relative", float(r))
        if self.distribution not in DISTRIBUTIONS:
            raise InputError(f"{label}.distribution", self.distribution,
                             f"one of {', '.join(DISTRIBUTIONS)}")

    @property
    def on_rig(self) -> bool:
        return self.parameter in RIG_PARAMETERS

    def factor(self, z: float) -> float:
        """Multiplier of the nominal value for a standard draw ``z``."""
        return 1.0 + self.relative * z

    def extremes(self) -> tuple[float, float]:
        """Smallest and largest multiplier this spread can produce."""
        reach = self.relative * (NORMAL_TRUNCATION if self.distribution == "normal" else 1.0)
        return 1.0 - reach, 1.0 + reach

    def to_dict(self) -> dict:
        return {"parameter": self.parameter, "relative": self.relative,
                "distribution": self.distribution}


def sample_generator(seed: int, index: int) -> np.random.Generator:
    """The random generator of sample ``index`` of run ``seed`` (independent of batching)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


@dataclass(frozen=True)
class SpreadSet:
    """Spreads of several parameters (at most one each), in :class:`PlantParams` field order."""

    spreads: tuple[Spread, ...] = ()

    def __post_init__(self):
        seen = set()
        for s in self.spreads:
            if s.parameter in seen:
                raise InputError(f"spread.{s.parameter}", s.relative, "one spread per parameter")
            seen.add(s.parameter)
        object.__setattr__(self, "spreads", tuple(sorted(self.spreads,
                                                          key=lambda s: _order(s.parameter))))

    @classmethod
    def uniform(cls, relative: float, parameters=DEFAULT_PARAMETERS,
                distribution: str = "uniform") -> SpreadSet:
        """The same relative spread on every parameter named."""
        return cls(tuple(Spread(p, relative, distribution) for p in parameters))

    @classmethod
    def from_dict(cls, data: dict, *, where: str = "spread") -> SpreadSet:
        """Parse the ``[spread]`` table (see the module docstring)."""
        if not isinstance(data, dict):
            raise InputError(where, data, "a [spread] table of parameter = relative spread")
        default = data.get("distribution", "uniform")
        if default not in DISTRIBUTIONS:
            raise InputError(f"{where}.distribution", default, f"one of {', '.join(DISTRIBUTIONS)}")
        out = []
        for key, value in data.items():
            if key == "distribution":
                continue
            if isinstance(value, dict):
                extra = [k for k in value if k not in ("relative", "distribution")]
                if extra or "relative" not in value:
                    raise InputError(f"{where}.{key}", value,
                                     "a number or a table with relative (and distribution)")
                out.append(Spread(key, value["relative"], value.get("distribution", default)))
            else:
                out.append(Spread(key, value, default))
        return cls(tuple(out))

    @classmethod
    def from_toml(cls, path) -> SpreadSet:
        """Read a spread file: a ``[spread]`` table and nothing else."""
        data = read_toml(path)
        extra = [k for k in data if k != "spread"]
        if extra or "spread" not in data:
            raise InputError(f"{path}", extra[0] if extra else "no [spread] table",
                             "a TOML file with one [spread] table")
        return cls.from_dict(data["spread"], where=f"{path}: spread")

    def merged(self, other: SpreadSet) -> SpreadSet:
        """This set with the spreads of ``other`` replacing or adding parameters."""
        mine = {s.parameter: s for s in self.spreads}
        mine.update({s.parameter: s for s in other.spreads})
        return SpreadSet(tuple(mine.values()))

    @property
    def parameters(self) -> tuple[str, ...]:
        return tuple(s.parameter for s in self.spreads)

    @property
    def plant_spreads(self) -> tuple[Spread, ...]:
        return tuple(s for s in self.spreads if not s.on_rig)

    @property
    def rig_spreads(self) -> tuple[Spread, ...]:
        return tuple(s for s in self.spreads if s.on_rig)

    def check(self, nominal: PlantParams, rig: RigParams | None = None) -> None:
        """Raise :class:`InputError` before any run if a spread can leave a field's valid range.

        Both extremes of every spread are applied (one parameter at a time, and all together),
        and the resulting plants (and rigs) validated.
        """
        rig = RigParams() if rig is None else rig
        for s in self.rig_spreads:
            for f in s.extremes():
                try:
                    rig.replace(**{s.parameter: getattr(rig, s.parameter) * f})
                except InputError as exc:
                    raise InputError(f"spread.{s.parameter}", s.relative,
                                     f"a spread keeping rig.{s.parameter} valid "
                                     f"({exc.expected})") from None
        for s in self.plant_spreads:
            for f in s.extremes():
                value = getattr(nominal, s.parameter) * f
                try:
                    nominal.replace(**{s.parameter: value})
                except InputError as exc:
                    raise InputError(
                        f"spread.{s.parameter}", s.relative,
                        f"a spread keeping {s.parameter} valid ({exc.expected})",
                    ) from None
        for pick in (0, 1):
            try:
                nominal.replace(**{s.parameter: getattr(nominal, s.parameter) * s.extremes()[pick]
                                   for s in self.plant_spreads})
            except InputError as exc:
                raise InputError(exc.field, exc.value,
                                 f"{exc.expected} at the extreme of the spreads") from None

    def draws(self, seed: int, index: int) -> np.ndarray:
        """Standard draws z (one per spread, in order) of sample ``index``."""
        rng = sample_generator(seed, index)
        z = np.empty(len(self.spreads))
        for k, s in enumerate(self.spreads):
            if s.distribution == "uniform":
                z[k] = 2.0 * rng.random() - 1.0
            else:
                z[k] = float(np.clip(rng.standard_normal(), -NORMAL_TRUNCATION, NORMAL_TRUNCATION))
        return z

    def sample(self, nominal: PlantParams, seed: int, index: int) -> PlantParams:
        """The true plant of sample ``index``."""
        return self.apply(nominal, self.draws(seed, index))

    def apply(self, nominal: PlantParams, z) -> PlantParams:
        """The true plant of standard draws ``z`` (one per spread, in order; uniform spreads
        reach their extremes at z = -1 and 1, so ``z`` in [-1, 1]^d is the parameter box)."""
        return nominal.replace(**{s.parameter: getattr(nominal, s.parameter) * s.factor(zk)
                                  for s, zk in zip(self.spreads, z) if not s.on_rig})

    def apply_rig(self, rig: RigParams, z, noise_seed: int) -> RigParams:
        """The rig of standard draws ``z`` with the noise seed ``noise_seed``."""
        changes = {s.parameter: getattr(rig, s.parameter) * s.factor(zk)
                   for s, zk in zip(self.spreads, z) if s.on_rig}
        return rig.replace(**changes, seed=int(noise_seed))

    def box(self) -> dict:
        """``{field: (lo, hi)}`` multipliers of every spread (its extremes)."""
        return {s.parameter: s.extremes() for s in self.spreads}

    def sample_rig(self, rig: RigParams, seed: int, index: int) -> RigParams:
        """The rig of sample ``index``: spreads applied and its own noise seed.

        The noise seed is drawn from ``SeedSequence([seed, index])`` too, so the noise of a
        sample does not depend on batching either; an ideal rig is returned unchanged.
        """
        if rig.is_ideal and not self.rig_spreads:
            return rig
        noise_seed = int(np.random.SeedSequence([int(seed), int(index), 1]).generate_state(1)[0])
        return self.apply_rig(rig, self.draws(seed, index), noise_seed)

    def to_list(self) -> list[dict]:
        return [s.to_dict() for s in self.spreads]


def changed_fields(plant: PlantParams, nominal: PlantParams) -> dict:
    """Fields of ``plant`` that differ from ``nominal``, by name."""
    return {f.name: getattr(plant, f.name) for f in dataclasses.fields(plant)
            if getattr(plant, f.name) != getattr(nominal, f.name)}
