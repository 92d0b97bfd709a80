"""Checks of a plugin's Mitsuba properties that Mitsuba does not make for Python plugins.

Mitsuba's loader refuses properties a C++ plugin never read ("unreferenced
property"), but not those of a plugin written in Python: a misspelt ``stepsize``
would pass without a word. mitvol's plugins call :func:`refuse_unread` at the end
of their constructor.
"""

from __future__ import annotations

import mitsuba as mi


def _describe(props: mi.Properties, key: str) -> str:
    kind = str(props.type(key)).rsplit(".", 1)[-1].lower()
    if props.type(key) == mi.Properties.Type.Object:
        return f"{kind} {props[key].class_name()}"
    return f"{kind} = {props.as_string(key)}"


def refuse_unread(props: mi.Properties, plugin: str, known) -> None:
    """Raise when ``props`` holds a property the plugin never read, naming it and
    the properties the plugin takes (``known``)."""
    unread = [k for k in props.unqueried() if not k.startswith("_arg_")]
    if unread:
        found = ", ".join(f'"{k}" ({_describe(props, k)})' for k in unread)
        raise ValueError(f"{plugin}: unknown propert{'y' if len(unread) == 1 else 'ies'} {found}: "
                         f"expected one of {', '.join(sorted(k for k in known if not k.startswith('(')))}"
                         + "".join(f", or {k.strip('()')}" for k in known if k.startswith("(")))
