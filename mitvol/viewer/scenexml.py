"""The scene file as an XML document: read once, rewritten to save the viewer's scene.

The viewer saves "the current scene" by editing the user's own file rather than
serialising Mitsuba objects: everything the viewer does not control (film, filter,
sampler type, media, emitters, comments) stays as the user wrote it. The edits are
the sensor (camera, image size, samples), the integrator's marching parameters and,
where the scene has one, the transfer function.

``$name`` references are resolved with the scene's ``<default>`` values (overridden
by the ``-D`` defines the viewer was started with) and the defaults dropped, so the
saved file renders the same image with a plain ``mi.load_file(path)``. Relative file
names are rewritten relative to where the file is saved.
"""

from __future__ import annotations

import copy
import os
import re
import xml.etree.ElementTree as ET

from ..io.files import atomic_write

# Properties that name files on disk (relative names resolve from the scene's folder).
_FILE_PROPERTIES = ("filename",)


def _parse(path: str) -> ET.ElementTree:
    # Keep the user's comments: the saved file should read like the one they wrote.
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    return ET.parse(path, parser)


class SceneDocument:
    """The parsed scene file with its ``$name`` references resolved."""

    def __init__(self, path: str, defines: dict[str, str] | None = None):
        self.path = os.path.abspath(path)
        self.folder = os.path.dirname(self.path)
        try:
            self.tree = _parse(self.path)
        except ET.ParseError as e:
            raise ValueError(f"scene_path = {path!r} is invalid: it is not XML ({e}); "
                             "expected a Mitsuba XML scene file") from None
        except UnicodeDecodeError as e:
            raise ValueError(f"scene_path = {path!r} is invalid: it is not text ({e.reason}); "
                             "expected a Mitsuba XML scene file") from None
        root = self.tree.getroot()
        if root.tag != "scene":
            raise ValueError(f"scene_path = {path!r} is invalid: its root element is <{root.tag}>; "
                             "expected a Mitsuba scene (<scene>)")
        values = {}
        for d in root.findall("default"):
            values[d.get("name")] = d.get("value")
            root.remove(d)
        _check_defines(path, root, values, defines or {})
        values.update(defines or {})
        self.values = values
        # Longest names first, so that $resolution is not read as $res + "olution".
        names = sorted(values, key=len, reverse=True)
        pattern = re.compile("|".join(r"\$" + re.escape(n) for n in names)) if names else None
        for el in root.iter():
            for key, value in el.attrib.items():
                if pattern is not None and "$" in value:
                    el.set(key, pattern.sub(lambda m: values[m.group(0)[1:]], value))
        self.sensor()       # refuse a scene without a sensor now, not at the first save

    # ------------------------------------------------------------------ lookups

    def sensor(self) -> ET.Element:
        el = self.tree.getroot().find("sensor")
        if el is None:
            raise ValueError(f"scene file {self.path!r} has no <sensor>: the viewer needs one")
        return el

    # ------------------------------------------------------------------ edits

    def scene_xml(self, camera: dict, render: dict, folder: str,
                  edit_extra=None) -> str:
        """The whole scene as it is shown, with relative file names valid from ``folder``.

        ``edit_extra(root)`` may edit the copy further (the transfer function)."""
        root = copy.deepcopy(self.tree.getroot())
        _edit_sensor(root.find("sensor"), camera, render["width"], render["height"], render["spp"])
        integrator = root.find("integrator")
        if integrator is not None and integrator.get("type") == "raymarch":
            if render.get("tolerance") is not None:
                # The tolerance chooses raymarch's step and threshold and needs jitter
                # off: all three are left to it
                remove_properties(integrator, ("step_size", "opacity_threshold", "jitter"))
                set_property(integrator, "float", "tolerance", _num(render["tolerance"]))
            elif "tolerance" in render or integrator.find("*[@name='tolerance']") is None:
                # Off (null), or never on: the state's step and jitter
                remove_properties(integrator, ("tolerance",))
                set_property(integrator, "float", "step_size", _num(render["step_size"]))
                set_property(integrator, "boolean", "jitter", "true" if render["jitter"] else "false")
        if edit_extra is not None:
            edit_extra(root)
        _relocate_files(root, self.folder, folder)
        root.insert(0, ET.Comment(" saved by mitvol view from "
                                  f"{os.path.relpath(self.path, folder)} "))
        ET.indent(root, space="    ")
        return ET.tostring(root, encoding="unicode") + "\n"

    def copy_root(self) -> ET.Element:
        """A copy of the document (``$name`` references resolved) to edit."""
        return copy.deepcopy(self.tree.getroot())

    def write_root(self, path: str, root: ET.Element) -> None:
        """Write ``root`` (an edited :meth:`copy_root`) to ``path``, its relative file
        names rewritten to be valid from there."""
        _relocate_files(root, self.folder, os.path.dirname(os.path.abspath(path)))
        write_text_atomic(path, ET.tostring(root, encoding="unicode") + "\n")

    def write_scene(self, path: str, camera: dict, render: dict, edit_extra=None) -> None:
        """Write :meth:`scene_xml` to ``path`` atomically (a temporary file, then a rename)."""
        folder = os.path.dirname(os.path.abspath(path))
        write_text_atomic(path, self.scene_xml(camera, render, folder, edit_extra))


_REFERENCE = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


def _check_defines(path: str, root: ET.Element, defaults: dict, defines: dict) -> None:
    """Refuse a ``-D`` name the scene neither declares nor uses, naming the ones it has
    (Mitsuba refuses it too, later and without the list). Scenes with ``<include>``
    may use names this file does not show: Mitsuba judges those."""
    if not defines or root.find(".//include") is not None:
        return
    known = set(defaults)
    for el in root.iter():
        for value in el.attrib.values():
            known.update(_REFERENCE.findall(value))
    for key, value in defines.items():
        if key not in known:
            names = ", ".join(sorted(known)) or "none"
            raise ValueError(f"-D {key}={value} is invalid: scene {os.path.basename(path)} has no parameter "
                             f"${key}; expected one of its parameters ({names})")


def set_property(parent: ET.Element, tag: str, name: str, value: str) -> ET.Element:
    """Set the ``<tag name=... value=...>`` child of ``parent``, replacing one of the
    same name whatever its type tag was."""
    remove_properties(parent, (name,))
    el = ET.SubElement(parent, tag, {"name": name, "value": value})
    return el


def remove_properties(parent: ET.Element, names) -> None:
    """Remove the children of ``parent`` that set any of the properties ``names``."""
    for child in list(parent):
        if child.get("name") in names and child.tag not in ("transform",):
            parent.remove(child)


def _num(x: float) -> str:
    return repr(float(x))


def _vec(v) -> str:
    return ", ".join(_num(x) for x in v)


def _edit_sensor(sensor: ET.Element, camera: dict, width: int, height: int, spp: int) -> None:
    for child in list(sensor):
        if child.tag == "transform" and child.get("name") == "to_world":
            sensor.remove(child)
        elif child.get("name") in ("fov", "fov_axis", "focal_length"):
            sensor.remove(child)
    # Mitsuba's perspective sensors interpret `fov` along x by default; the viewer
    # keeps x_fov, so the axis is written explicitly.
    ET.SubElement(sensor, "string", {"name": "fov_axis", "value": "x"})
    ET.SubElement(sensor, "float", {"name": "fov", "value": _num(camera["fov"])})
    tr = ET.SubElement(sensor, "transform", {"name": "to_world"})
    ET.SubElement(tr, "lookat", {"origin": _vec(camera["origin"]), "target": _vec(camera["target"]),
                                 "up": _vec(camera["up"])})
    film = sensor.find("film")
    if film is None:
        film = ET.SubElement(sensor, "film", {"type": "hdrfilm"})
    set_property(film, "integer", "width", str(int(width)))
    set_property(film, "integer", "height", str(int(height)))
    for name in ("crop_offset_x", "crop_offset_y", "crop_width", "crop_height"):
        for child in film.findall(f"*[@name='{name}']"):
            film.remove(child)
    sampler = sensor.find("sampler")
    if sampler is None:
        sampler = ET.SubElement(sensor, "sampler", {"type": "independent"})
    set_property(sampler, "integer", "sample_count", str(int(spp)))


def _relocate_files(root: ET.Element, src_folder: str, dst_folder: str) -> None:
    """Rewrite relative file names, resolved from ``src_folder``, relative to ``dst_folder``."""
    if os.path.abspath(src_folder) == os.path.abspath(dst_folder):
        return
    for el in root.iter():
        if el.get("name") in _FILE_PROPERTIES or el.tag == "include":
            attr = "value" if el.tag != "include" else "filename"
            value = el.get(attr)
            if value and not os.path.isabs(value):
                full = os.path.normpath(os.path.join(src_folder, value))
                el.set(attr, os.path.relpath(full, dst_folder))


def write_text_atomic(path: str, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and a rename."""
    with atomic_write(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
