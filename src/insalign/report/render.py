"""Prose from templates, and the one Markdown → HTML renderer.

Library code computes; the templates in ``insalign/report/templates/`` (Jinja2) write the prose of
``align summary``'s first paragraph and of the assignment report from plain data
dictionaries. Numbers reach a template as :class:`Num` — an SI value and the key that says
where it was read (``lkf-mc:summary:states.psi_D.final_mean_error``) — or inside a
:class:`Tree` that wraps a whole dictionary (the ``align summary --json`` one, the
observability JSON) and hands out a :class:`Num` for every leaf. Formatting a number in a
template (``{{ n | u("arcmin", "+.3g") }}``, or ``{{ n }}`` with its default unit) registers it
in the :class:`Values` of the rendering, so that list holds exactly the numbers the text shows,
each with its source.

HTML comes from the Markdown with markdown-it-py (CommonMark + tables); nothing here writes
HTML by hand except the page frame and its style sheet (``templates/report.css``).
"""

from __future__ import annotations

import contextvars
import math
from importlib import resources

import numpy as np

from insalign.core import units
from insalign.core.text import plural

#: SI → display factor of every unit a template may ask for.
UNIT_FACTOR = {
    "1": 1.0, "%": 100.0, "s": 1.0, "min": 1.0 / 60.0,
    "m/s": 1.0, "mm/s": 1e3, "µm/s": 1e6,
    "rad": 1.0, "deg": 1.0 / units.DEG, "°": 1.0 / units.DEG, "arcmin": 1.0 / units.ARCMIN,
    "′": 1.0 / units.ARCMIN, "arcsec": 1.0 / units.ARCSEC,
    "m/s^2": 1.0, "mg": 1.0 / units.MILLI_G, "µg": 1.0 / units.MICRO_G,
    "rad/s": 1.0, "deg/h": 1.0 / units.DEG_PER_HOUR, "°/h": 1.0 / units.DEG_PER_HOUR,
    "nT": 1.0, "µT": 1e-3, "ppm": 1e6,
}


def fmt(v, unit: str = "1", spec: str = ".3g") -> str:
    """``v`` (SI) in ``unit`` with a format spec; e-notation tidied (``1.2e−5``), Unicode minus."""
    if v is None or isinstance(v, str):
        return "—" if v is None else v
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    x = float(v)
    if not math.isfinite(x):
        return "—"
    if isinstance(v, (int, np.integer)) and unit == "1" and spec in (".3g", "d"):
        return str(int(v)).replace("-", "−")
    s = format(x * UNIT_FACTOR[unit], spec)
    if "e" in s:
        m, e = s.split("e")
        s = f"{m}e{int(e)}"
    return s.replace("-", "−")


# ============================================================================ traced values

class Values:
    """Every number a rendering shows: key → (SI value or str/bool/None, unit shown)."""

    def __init__(self) -> None:
        self.items: dict[str, tuple[object, str]] = {}

    def put(self, key: str, value, unit: str = "1") -> None:
        if isinstance(value, (np.bool_, bool)):
            value = bool(value)
        elif isinstance(value, (np.integer, int)):
            value = int(value)
        elif isinstance(value, (np.floating, float)):
            value = float(value) if math.isfinite(float(value)) else None
        self.items.setdefault(key, (value, unit))

    def as_dict(self) -> dict:
        return {k: {"value": v, "unit": u} for k, (v, u) in self.items.items()}


_VALUES: contextvars.ContextVar[Values | None] = contextvars.ContextVar("insalign_values", default=None)


class Num:
    """One number (SI) with its source key and the unit/format it is shown in by default."""

    __slots__ = ("key", "value", "unit", "spec")

    def __init__(self, key: str, value, unit: str = "1", spec: str = ".3g") -> None:
        if isinstance(value, np.generic):
            value = value.item()
        self.key, self.value, self.unit, self.spec = key, value, unit, spec

    def show(self, unit: str | None = None, spec: str | None = None) -> str:
        unit = self.unit if unit is None else unit
        reg = _VALUES.get()
        if reg is not None:
            reg.put(self.key, self.value, unit)
        return fmt(self.value, unit, self.spec if spec is None else spec)

    def __str__(self) -> str:
        return self.show()

    def __bool__(self) -> bool:
        return bool(self.value)

    def __eq__(self, other) -> bool:
        return self.value == (other.value if isinstance(other, Num) else other)

    def __hash__(self) -> int:
        return hash(self.key)

    def __lt__(self, other) -> bool:
        return self.value < (other.value if isinstance(other, Num) else other)

    def __gt__(self, other) -> bool:
        return self.value > (other.value if isinstance(other, Num) else other)

    def __float__(self) -> float:
        return float(self.value)

    def __repr__(self) -> str:
        return f"Num({self.key!r}, {self.value!r})"


class Tree:
    """A read-only view of a nested dict/list whose leaves come out as :class:`Num`.

    ``Tree(summary, "lkf-mc:summary:").states.psi_D.final_mean_error`` is the Num with key
    ``lkf-mc:summary:states.psi_D.final_mean_error``; list items are reached by index or, for
    lists of records, by their ``state`` / ``name`` field. ``raw`` is the wrapped object.
    """

    __slots__ = ("raw", "_key")

    def __init__(self, raw, key: str) -> None:
        self.raw, self._key = raw, key

    def _child(self, k):
        raw = self.raw
        if isinstance(raw, list):
            if isinstance(k, int) or (isinstance(k, str) and k.isdigit()):
                v = raw[int(k)]
            else:
                v = next((x for x in raw if isinstance(x, dict) and x.get("state", x.get("name")) == k), None)
                if v is None:
                    raise KeyError(f"{self._key}: no item {k!r}")
        else:
            v = raw[k]
        key = f"{self._key}{'' if self._key.endswith(':') else '.'}{k}"
        return Tree(v, key) if isinstance(v, (dict, list)) else Num(key, v)

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            return self._child(name)
        except (KeyError, IndexError, TypeError):
            raise AttributeError(f"{self._key}: no {name!r}") from None

    def __getitem__(self, k):
        return self._child(k)

    def __contains__(self, k) -> bool:
        return k in self.raw

    def __iter__(self):
        if isinstance(self.raw, list):
            return (self._child(i) for i in range(len(self.raw)))
        return iter(self.raw)

    def __len__(self) -> int:
        return len(self.raw)

    def __bool__(self) -> bool:
        return bool(self.raw)


# ============================================================================ templates

def environment():
    """The Jinja2 environment of ``insalign/report/templates`` (StrictUndefined: a missing key is an error)."""
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("insalign.report", "templates"),
                             undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
                             autoescape=False, finalize=_finalize)
    env.filters["u"] = _show
    env.filters["fmt"] = lambda v, unit="1", spec=".3g": fmt(v, unit, spec)
    env.filters["plural"] = plural
    env.filters["pct"] = lambda n, spec=".0f": _show(n, "%", spec) + " %"
    env.globals["fmt"] = fmt
    return env


def _finalize(v):
    return v.show() if isinstance(v, Num) else ("" if v is None else v)


def _show(n, unit: str | None = None, spec: str | None = None) -> str:
    if isinstance(n, Num):
        return n.show(unit, spec)
    return fmt(n, unit or "1", spec or ".3g")


def render(template: str, values: Values | None = None, **context) -> str:
    """Render a template of ``insalign/report/templates``; numbers shown are registered in ``values``."""
    token = _VALUES.set(values)
    try:
        return environment().get_template(template).render(**context)
    finally:
        _VALUES.reset(token)


def template_text(name: str) -> str:
    return resources.files("insalign.report").joinpath("templates", name).read_text(encoding="utf-8")


# ============================================================================ Markdown → HTML

def markdown_to_html(markdown: str, title: str) -> str:
    """A standalone HTML page of the Markdown (CommonMark + tables, raw HTML kept)."""
    import html

    from markdown_it import MarkdownIt

    body = MarkdownIt("commonmark", {"html": True, "typographer": False}).enable("table").render(markdown)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{html.escape(title)}</title><style>{template_text('report.css')}</style></head>\n<body>\n"
            f"{body}</body></html>\n")
