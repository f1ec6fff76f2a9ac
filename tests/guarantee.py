"""Recomputing a selection's deviations from scratch, with the measure it used (the epsilon guarantee)."""

from __future__ import annotations

from pcsel.deviation import Surfaces, surface_deviation, window_motion
from pcsel.hausdorff import hausdorff
from pcsel.interpolation import interpolate, interpolation_parameter
from pcsel.pipeline import deviation_radius
from pcsel.refinement import window_radius
from pcsel.transport import transport_plan


def segment_deviations(sel, seg) -> list[float]:
    """Deviation of every interior node of ``seg`` from the interpolation between its ends, recomputed
    with the public pieces: the transport plan, then the cloud interpolate and the Hausdorff distance
    (``samples``) or the window's motion and the surface deviation (``surface``)."""
    p = sel.parameters
    nodes = list(seg.nodes)
    f, l = nodes[0], nodes[-1]
    area = {c.node: c.area for c in sel.components}
    plan = transport_plan(sel.dense[f], sel.dense[l], measure=p["measure"], seed=p["seed"])
    ts = [interpolation_parameter(area[f], area[o], area[l], j / (len(nodes) - 1))
          for j, o in enumerate(nodes[1:-1], start=1)]
    if p.get("deviation", "samples") == "samples":
        return [hausdorff(sel.dense[o], interpolate(sel.dense[f], sel.dense[l], plan, t))
                for o, t in zip(nodes[1:-1], ts)]
    surfaces = Surfaces([sel.surfaces[n] for n in nodes])
    radius = window_radius(deviation_radius(p.get("resolution")), sel.dense[f], sel.dense[l])
    motion = window_motion(surfaces[0], surfaces[len(nodes) - 1], sel.dense[f], sel.dense[l], plan, radius=radius)
    out = []
    for j, t in enumerate(ts, start=1):
        d = surface_deviation(surfaces, j, 0, len(nodes) - 1, motion, t)
        assert d.exact
        out.append(d.value)
    return out
