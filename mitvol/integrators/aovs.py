"""The ``aovs`` parameter of ``raymarch``: extra output channels, as Mitsuba's ``aov``
integrator names them (``"name:type,name:type"``)."""

from __future__ import annotations

import drjit as dr

#: AOV types: the channel suffixes each one writes.
AOV_CHANNELS = {
    "depth": ("T",),             # distance from the ray origin to the entry of the first volume
    "opacity": ("A",),           # accumulated opacity 1 - T (mean over channels)
    "entry": ("X", "Y", "Z"),    # world position where the ray enters the first volume
    "exit": ("X", "Y", "Z"),     # world position where the march ends
    "steps": ("N",),             # number of marching steps taken
}


def parse_aovs(spec: str) -> list[tuple[str, str]]:
    """``"name:type,name:type"`` to ``[(name, type)]``."""
    out = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        name, sep, kind = item.partition(":")
        if not sep or not name or kind not in AOV_CHANNELS:
            raise ValueError(
                f'raymarch: aovs entry "{item}" is invalid: expected "name:type" with type '
                f"one of {sorted(AOV_CHANNELS)}")
        out.append((name, kind))
    return out


def aov_names(aovs) -> list[str]:
    """The film channels of the parsed ``aovs``."""
    return [f"{name}.{c}" for name, kind in aovs for c in AOV_CHANNELS[kind]]


def aov_values(aovs, entered, t_begin, p_entry, p_exit, T, n_steps) -> list:
    """The channels of the parsed ``aovs``, from the march's results (``T``: mean
    transmittance). Only the AOVs asked for are traced."""
    import mitsuba as mi

    values = {
        "depth": lambda: [dr.select(entered, t_begin, 0.0)],
        "opacity": lambda: [1.0 - T],
        "entry": lambda: list(dr.select(entered, p_entry, 0.0)),
        "exit": lambda: list(dr.select(entered, p_exit, 0.0)),
        "steps": lambda: [mi.Float(n_steps)],
    }
    return [x for _, kind in aovs for x in values[kind]()]
