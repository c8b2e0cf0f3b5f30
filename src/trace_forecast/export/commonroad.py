"""Export a forecast to CommonRoad XML: the target's prediction becomes the forecast hypotheses.

``export_commonroad(scenario, hypotheses, t0_s, path)`` writes the imported file back (same
version, same lanelets, obstacles and planning problems) with one change: the target vehicle's
recorded trajectory is replaced by a **set-based prediction** (CommonRoad ``occupancySet``): for
every forecast step, one occupancy whose shape is the group of the target's footprint rectangles of
all B hypotheses at that time. Its ``initialState`` is the hypotheses' mean state at ``t0_s``. Any
CommonRoad tool (commonroad-io's reader, planners, the drivability checker) reads it as the
target's predicted occupancy. Written with the standard library; no optional package needed.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError, TrajectoryError


def _num(v: float) -> str:
    return repr(float(v))


def _exact(parent: ET.Element, tag: str, value: float | int) -> None:
    e = ET.SubElement(ET.SubElement(parent, tag), "exact")
    e.text = str(int(value)) if isinstance(value, (int, np.integer)) else _num(value)


def _state_element(tag: str, state: np.ndarray, step: int) -> ET.Element:
    el = ET.Element(tag)
    pt = ET.SubElement(ET.SubElement(el, "position"), "point")
    ET.SubElement(pt, "x").text = _num(state[0])
    ET.SubElement(pt, "y").text = _num(state[1])
    _exact(el, "orientation", float(state[2]))
    _exact(el, "time", int(step))
    _exact(el, "velocity", float(state[3]))
    _exact(el, "acceleration", 0.0)
    return el


def _rectangle(parent: ET.Element, length_m: float, width_m: float, state: np.ndarray) -> None:
    r = ET.SubElement(parent, "rectangle")
    ET.SubElement(r, "length").text = _num(length_m)
    ET.SubElement(r, "width").text = _num(width_m)
    ET.SubElement(r, "orientation").text = _num(math.remainder(float(state[2]), 2 * math.pi))
    c = ET.SubElement(r, "center")
    ET.SubElement(c, "x").text = _num(state[0])
    ET.SubElement(c, "y").text = _num(state[1])


def _steps(t0_s: float, dt_s: float, n: int, file_dt_s: float, where: str) -> np.ndarray:
    """File time steps of the hypothesis waypoints (the grid must sit on the file's steps)."""
    k0, k = t0_s / file_dt_s, dt_s / file_dt_s
    for name, val in (("t0_s", k0), ("dt_s", k)):
        if abs(val - round(val)) > 1e-6 or val < 0 or (name == "dt_s" and round(val) < 1):
            raise TrajectoryError(
                f"{where}: {name} must be a whole number of the file's {file_dt_s:g} s steps "
                f"(got {name} = {t0_s if name == 't0_s' else dt_s:g} s); resample the hypotheses"
            )
    return round(k0) + round(k) * np.arange(n)


def export_commonroad(scenario: Any, hypotheses: np.ndarray, t0_s: float, path: str | Path) -> Path:
    """Write ``scenario`` (an imported CommonRoad file) with ``hypotheses`` as the target's prediction.

    Args:
        scenario: a scenario from :func:`trace_forecast.scenario.commonroad.load_commonroad`.
        hypotheses: ``(B, T, 4)`` [x m, y m, heading rad, speed m/s] (or ``(B, T, 2)``, heading
            and speed then derived) on the scenario's ``dt_s`` grid from ``t0_s``; waypoint 0 is
            the forecast's start.
        t0_s: time of waypoint 0 [s] in the recording's clock.
        path: the XML file to write.

    Returns:
        The path written.
    """
    from ..scenario.commonroad.reader import parse_xml
    from ..sim.kinematics import derive_states

    rec = getattr(scenario, "recording", None)
    where = getattr(scenario, "source", "") or getattr(scenario, "id", "scenario")
    if rec is None or scenario.target_id is None:
        raise ScenarioError(
            where, "recording", "export_commonroad needs a scenario imported from a CommonRoad file"
        )
    h = np.asarray(hypotheses, dtype=float)
    if h.ndim == 2:
        h = h[None]
    if h.ndim != 3 or h.shape[2] not in (2, 4) or h.shape[1] < 2 or h.shape[0] < 1:
        raise TrajectoryError(
            f"export_commonroad: hypotheses must be (B, T>=2, 4) or (B, T>=2, 2), got {h.shape}"
        )
    if h.shape[2] == 2:
        h = derive_states(h, scenario.dt_s)
    if not np.isfinite(h).all():
        raise TrajectoryError("export_commonroad: hypotheses hold non-finite values; drop them")
    steps = _steps(float(t0_s), scenario.dt_s, h.shape[1], rec.dt_s, where)
    root = parse_xml(scenario.source)
    target = _find_obstacle(root, scenario.target_id, where)
    veh = rec.vehicle(scenario.target_id)
    for tag in ("initialState", "trajectory", "occupancySet"):
        for el in target.findall(tag):
            target.remove(el)
    start = h[:, 0].mean(axis=0)
    start[2] = math.atan2(np.sin(h[:, 0, 2]).mean(), np.cos(h[:, 0, 2]).mean())
    # Keep the schema's element order: type / role, shape, initialState, then the prediction.
    shape_idx = list(target).index(target.find("shape"))
    target.insert(shape_idx + 1, _state_element("initialState", start, int(steps[0])))
    occ_set = ET.Element("occupancySet")
    for j in range(1, h.shape[1]):
        occ = ET.SubElement(occ_set, "occupancy")
        shp = ET.SubElement(occ, "shape")
        for b in range(h.shape[0]):
            _rectangle(shp, veh.length_m, veh.width_m, h[b, j])
        _exact(occ, "time", int(steps[j]))
    target.insert(shape_idx + 2, occ_set)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    ET.indent(root, space="  ")
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)
    return out


def _find_obstacle(root: ET.Element, oid: int, where: str) -> ET.Element:
    for el in list(root.findall("dynamicObstacle")) + list(root.findall("obstacle")):
        if el.get("id") == str(oid):
            return el
    raise ScenarioError(where, f"obstacle[id={oid}]", "the target is not in the file any more")
