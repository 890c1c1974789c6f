"""Display and lamp families of the procedural CAD catalog.

Displays: flat monitors on a pedestal or a V-shaped foot, curved monitors, all-in-one computers
and televisions on two feet or a central stand; the screen faces -y. Monitors are 0.48-0.72 m
wide and 0.35-0.55 m high with their stand, televisions 0.72-1.45 m wide. Lamps: table lamps
with a drum or cone shade (inf), mushroom lamps (inf), articulated desk lamps, and floor lamps
with a drum shade (inf), a torchiere bowl (inf), an arc or a tripod. Family names start with
"table_", "desk_" or "floor_" so rooms can tell a lamp for a nightstand from one for the floor.
Local frame: floor z = 0, centred on x = 0, front toward -y.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from sim.catalog.shapes import (
    EMBED_M,
    SEGMENTS,
    Design,
    Family,
    ParamSampler,
    block,
    cylinder,
    ellipsoid,
    mirrored_x,
    polyline_rod,
    prism_x,
    prism_z,
    revolved,
    rod,
    rounded_block,
    union,
)


class _Screen:
    """A flat panel with a smaller electronics housing behind it, its bottom edge at ``bottom`` (m)."""

    def __init__(self, width: float, height: float, thickness: float, bottom: float):
        self.width, self.height, self.thickness, self.bottom = width, height, thickness, bottom
        self.front_y = -thickness / 2

    def solid(self) -> list[m3d.Manifold]:
        top = self.bottom + self.height
        panel = rounded_block((-self.width / 2, self.front_y, self.bottom), (self.width / 2, self.front_y + self.thickness, top), 0.008)
        housing = block((-0.3 * self.width, self.front_y + self.thickness - EMBED_M, self.bottom + 0.15 * self.height),
                        (0.3 * self.width, self.front_y + self.thickness + 0.025, self.bottom + 0.75 * self.height))
        return [panel, housing]

    @property
    def back_y(self) -> float:
        """The rear face of the housing (m)."""
        return self.front_y + self.thickness + 0.025


def _monitor_screen(p: ParamSampler) -> _Screen:
    width = p.uniform("screen_width", 0.48, 0.72)
    aspect = p.uniform("aspect", 0.42, 0.6)
    return _Screen(width, width * aspect, p.uniform("panel_thickness", 0.012, 0.03), p.uniform("screen_lift", 0.07, 0.14))


def pedestal_monitor(p: ParamSampler) -> Design:
    """Monitor on a neck rising from a rectangular or round foot plate."""
    screen = _monitor_screen(p)
    foot_d = p.uniform("foot_depth", 0.15, 0.22)
    neck_y = screen.back_y + 0.01
    parts = screen.solid()
    parts.append(block((-0.035, screen.back_y - 0.02, 0.01), (0.035, neck_y + 0.01, screen.bottom + 0.6 * screen.height)))
    foot_y0 = neck_y + 0.02 - foot_d
    if p.choice("foot", ("rectangular", "round")) == "round":
        parts.append(cylinder((0.0, (foot_y0 + neck_y + 0.02) / 2), 0.0, 0.015, foot_d / 2, segments=SEGMENTS + 8))
    else:
        foot_w = p.uniform("foot_width", 0.18, 0.28)
        parts.append(rounded_block((-foot_w / 2, foot_y0, 0.0), (foot_w / 2, neck_y + 0.02, 0.015), 0.03))
    return Design(union(parts), "none")


def v_foot_monitor(p: ParamSampler) -> Design:
    """Monitor whose neck stands on a V-shaped foot opening toward the viewer."""
    screen = _monitor_screen(p)
    spread, reach = p.uniform("foot_spread", 0.2, 0.34), p.uniform("foot_reach", 0.13, 0.2)
    neck_y = screen.back_y + 0.015
    parts = screen.solid()
    parts.append(rod((0.0, neck_y, 0.01), (0.0, screen.back_y - 0.01, screen.bottom + 0.55 * screen.height), 0.022))
    parts += mirrored_x(rod((0.0, neck_y, 0.008), (spread / 2, neck_y - reach, 0.008), 0.012))
    parts.append(cylinder((0.0, neck_y), 0.0, 0.03, 0.03))
    return Design(union(parts), "none")


def curved_monitor(p: ParamSampler) -> Design:
    """Curved ultra-wide monitor: a panel bent on a circle arc about a centre in front of it, on a pedestal."""
    width, aspect = p.uniform("screen_width", 0.6, 0.85), p.uniform("aspect", 0.36, 0.45)
    radius, thickness = p.uniform("curve_radius", 1.0, 1.8), p.uniform("panel_thickness", 0.015, 0.03)
    bottom = p.uniform("screen_lift", 0.08, 0.14)
    half_angle = width / 2 / radius
    angles = np.linspace(-half_angle, half_angle, 13) + np.pi / 2
    centre_y = -radius
    outer = np.column_stack([radius * np.cos(angles), centre_y + radius * np.sin(angles)])
    inner = np.column_stack([(radius - thickness) * np.cos(angles[::-1]), centre_y + (radius - thickness) * np.sin(angles[::-1])])
    height = width * aspect
    parts = [prism_z(np.vstack([outer, inner]), bottom, bottom + height)]
    parts.append(block((-0.04, -EMBED_M, 0.01), (0.04, 0.04, bottom + 0.6 * height)))
    parts.append(rounded_block((-0.14, -0.13, 0.0), (0.14, 0.06, 0.016), 0.04))
    return Design(union(parts), "none")


def all_in_one(p: ParamSampler) -> Design:
    """All-in-one computer: a screen with a deep chin, on a single slanted plate foot."""
    screen = _monitor_screen(p)
    chin = p.uniform("chin_height", 0.04, 0.08)
    parts = screen.solid()
    parts.append(block((-screen.width / 2, screen.front_y, screen.bottom - chin), (screen.width / 2, screen.front_y + screen.thickness + 0.01, screen.bottom + EMBED_M)))
    foot_d = p.uniform("foot_depth", 0.16, 0.2)
    plate_w = p.uniform("foot_width", 0.14, 0.22)
    back = screen.back_y
    profile = [(back - foot_d, 0.0), (back + 0.04, 0.0), (back + 0.02, screen.bottom + 0.5 * screen.height),
               (back - 0.01, screen.bottom + 0.5 * screen.height), (back + 0.01, 0.012), (back - foot_d, 0.012)]
    parts.append(prism_x(profile, -plate_w / 2, plate_w / 2))
    return Design(union(parts), "none")


def _television(p: ParamSampler) -> _Screen:
    width = p.uniform("screen_width", 0.72, 1.45)
    return _Screen(width, width * 0.5625, p.uniform("panel_thickness", 0.03, 0.06), p.uniform("screen_lift", 0.05, 0.12))


def television_feet(p: ParamSampler) -> Design:
    """Television on two blade feet near its ends."""
    tv = _television(p)
    foot_x, foot_d = tv.width / 2 * p.uniform("foot_position", 0.6, 0.9), p.uniform("foot_depth", 0.2, 0.3)
    foot = [rod((foot_x, 0.0, tv.bottom + 0.05), (foot_x - 0.05, -foot_d / 2, 0.012), 0.012),
            rod((foot_x, 0.0, tv.bottom + 0.05), (foot_x - 0.05, foot_d / 2, 0.012), 0.012)]
    parts = tv.solid() + [m for part in foot for m in mirrored_x(part)]
    parts += mirrored_x(block((foot_x - 0.015, -0.015, tv.bottom - 0.01), (foot_x + 0.015, 0.015, tv.bottom + 0.08)))
    return Design(union(parts), "none")


def television_stand(p: ParamSampler) -> Design:
    """Television on a central neck and a wide base plate."""
    tv = _television(p)
    base_w, base_d = tv.width * p.uniform("base_ratio", 0.3, 0.5), p.uniform("base_depth", 0.2, 0.28)
    parts = tv.solid()
    parts.append(block((-0.06, tv.back_y - 0.02, 0.01), (0.06, tv.back_y + 0.02, tv.bottom + 0.4 * tv.height)))
    parts.append(rounded_block((-base_w / 2, tv.back_y - base_d + 0.04, 0.0), (base_w / 2, tv.back_y + 0.04, 0.02), 0.04))
    return Design(union(parts), "none")


DISPLAY_FAMILIES = (
    Family("monitor_pedestal", pedestal_monitor),
    Family("tv_feet", television_feet),
    Family("monitor_v_foot", v_foot_monitor),
    Family("monitor_curved", curved_monitor),
    Family("tv_stand", television_stand),
    Family("all_in_one", all_in_one),
)
"""Display families, in the order variants cycle through them."""


def _shade(bottom_r: float, top_r: float, z0: float, z1: float, wall: float = 0.006) -> m3d.Manifold:
    """A lamp shade: an open frustum shell with a diffuser disc near its top, axis on z."""
    shell = [(bottom_r - wall, z0), (bottom_r, z0), (top_r, z1), (top_r - wall, z1)]
    disc_z = z1 - 0.2 * (z1 - z0)
    disc_r = bottom_r + (top_r - bottom_r) * 0.8 - wall / 2
    return union([revolved(shell), cylinder((0, 0), disc_z, disc_z + 0.008, disc_r, segments=40)])


def _dome_shell(radius: float, height: float, top_z: float, wall: float = 0.01) -> m3d.Manifold:
    """A thin quarter-ellipse dome, open below, its apex at ``top_z`` on the z axis."""
    angles = np.linspace(0.0, np.pi / 2, 8)
    outer = [(radius * np.cos(t), top_z - height + height * np.sin(t)) for t in angles]
    inner = [((radius - wall) * np.cos(t), top_z - height + (height - wall) * np.sin(t)) for t in angles[::-1]]
    return revolved([*outer, *inner])


def _shade_radii(p: ParamSampler, diameter: tuple[float, float]) -> tuple[float, float]:
    bottom_r = p.uniform("shade_diameter", *diameter) / 2
    cone = p.choice("shade", ("drum", "cone", "empire"))
    return (bottom_r, bottom_r) if cone == "drum" else (bottom_r, bottom_r * (0.75 if cone == "cone" else 0.55))


def table_lamp(p: ParamSampler) -> Design:
    """Table lamp: a vase, column or ginger-jar base, a stem and a drum, cone or empire shade (inf)."""
    height = p.uniform("height", 0.42, 0.7)
    base = p.choice("base", ("vase", "column", "jar"))
    base_r, base_h = p.uniform("base_radius", 0.06, 0.1), height * p.uniform("base_fraction", 0.3, 0.45)
    bottom_r, top_r = _shade_radii(p, (0.25, 0.42))
    shade_h = min(height * 0.42, p.uniform("shade_height", 0.18, 0.3))
    if base == "vase":
        profile = [(0.0, 0.0), (base_r * 0.7, 0.0), (base_r, base_h * 0.4), (base_r * 0.45, base_h), (0.0, base_h)]
    elif base == "column":
        profile = [(0.0, 0.0), (base_r, 0.0), (base_r, 0.02), (base_r * 0.45, 0.03), (base_r * 0.45, base_h), (0.0, base_h)]
    else:
        profile = [(0.0, 0.0), (base_r * 0.6, 0.0)] + [(base_r * np.sin(t), base_h * (1 - np.cos(t)) / 2) for t in np.linspace(0.3, np.pi - 0.3, 7)] + [(0.0, base_h)]
    z_shade = height - shade_h
    stem_top = z_shade + 0.8 * shade_h + 0.004
    parts = [revolved(profile, segments=32), cylinder((0, 0), base_h - EMBED_M, stem_top, 0.008, segments=12),
             _shade(bottom_r, top_r, z_shade, height)]
    return Design(union(parts), "inf")


def mushroom_lamp(p: ParamSampler) -> Design:
    """Mushroom lamp: a dome shade on a short round stem and foot (inf)."""
    height, dome_r = p.uniform("height", 0.28, 0.45), p.uniform("dome_radius", 0.12, 0.22)
    dome_h = dome_r * p.uniform("dome_flatness", 0.55, 0.9)
    stem_r = p.uniform("stem_radius", 0.025, 0.05)
    foot_r = p.uniform("foot_radius", 0.07, 0.13)
    parts = [_dome_shell(dome_r, dome_h, height), cylinder((0, 0), 0.0, height - 0.005, stem_r, segments=24),
             cylinder((0, 0), 0.0, 0.02, foot_r, segments=32)]
    return Design(union(parts), "inf")


def desk_arm_lamp(p: ParamSampler) -> Design:
    """Articulated desk lamp: round foot, two arm segments with ball joints, a cone head tilted forward."""
    foot_r = p.uniform("foot_radius", 0.07, 0.1)
    lower, upper = p.uniform("lower_arm", 0.25, 0.35), p.uniform("upper_arm", 0.25, 0.35)
    lean = np.radians(p.uniform("lower_lean_deg", 5.0, 25.0))
    reach = np.radians(p.uniform("upper_drop_deg", -10.0, 20.0))
    elbow = np.array([0.0, lower * np.sin(lean), 0.03 + lower * np.cos(lean)])
    wrist = elbow + upper * np.array([0.0, -np.cos(reach), -np.sin(reach)])
    head_r = p.uniform("head_radius", 0.06, 0.09)
    head = revolved([(0.01, 0.0), (0.018, 0.0), (head_r, -0.12), (head_r - 0.006, -0.12), (0.012, -0.008), (0.0, -0.008), (0.0, 0.0)], segments=24)
    head = head.rotate((-float(np.degrees(p.uniform("head_tilt_deg", 20.0, 50.0))), 0.0, 0.0)).translate(tuple(wrist))
    parts = [cylinder((0, 0), 0.0, 0.03, foot_r, segments=32),
             polyline_rod([(0.0, 0.0, 0.02), tuple(elbow), tuple(wrist)], 0.009),
             ellipsoid(elbow, (0.018, 0.018, 0.018), 12), head]
    return Design(union(parts), "none")


def floor_drum_lamp(p: ParamSampler) -> Design:
    """Floor lamp: a weighted disc base, a straight pole and a drum or cone shade (inf)."""
    height = p.uniform("height", 1.4, 1.8)
    base_r = p.uniform("base_radius", 0.13, 0.2)
    bottom_r, top_r = _shade_radii(p, (0.35, 0.5))
    shade_h = p.uniform("shade_height", 0.25, 0.38)
    z_shade = height - shade_h
    parts = [cylinder((0, 0), 0.0, 0.03, base_r, segments=40), cylinder((0, 0), 0.02, z_shade + 0.8 * shade_h + 0.004, 0.012, segments=12),
             _shade(bottom_r, top_r, z_shade, height)]
    return Design(union(parts), "inf")


def torchiere_lamp(p: ParamSampler) -> Design:
    """Torchiere: a pole carrying an upward-facing bowl (inf)."""
    height, bowl_r = p.uniform("height", 1.6, 1.9), p.uniform("bowl_radius", 0.15, 0.25)
    base_r = p.uniform("base_radius", 0.13, 0.18)
    bowl_h = bowl_r * 0.6
    bowl = _dome_shell(bowl_r, bowl_h, 0.0, 0.008).mirror((0.0, 0.0, 1.0)).translate((0.0, 0.0, height - bowl_h))
    parts = [bowl, cylinder((0, 0), 0.0, 0.025, base_r, segments=40),
             cylinder((0, 0), 0.02, height - bowl_h + 0.004, 0.013, segments=12)]
    return Design(union(parts), "inf")


def arc_floor_lamp(p: ParamSampler) -> Design:
    """Arc lamp: a heavy block base, a pole that curves over toward +x and a hanging dome shade."""
    height, reach = p.uniform("height", 1.8, 2.1), p.uniform("reach", 0.9, 1.4)
    dome_r = p.uniform("dome_radius", 0.18, 0.26)
    base = p.uniform("base_size", 0.25, 0.35)
    x0, pole_top = -reach / 2, height * p.uniform("pole_fraction", 0.45, 0.6)
    end_angle = np.radians(25.0)
    semi_x, semi_z = reach / (1 + np.cos(end_angle)), height - 0.02 - pole_top
    angles = np.linspace(np.pi, end_angle, 9)
    arc = [(x0 + semi_x * (1 + np.cos(t)), 0.0, pole_top + semi_z * np.sin(t)) for t in angles]
    path = [(x0, 0.0, 0.05), *arc]
    tip = np.array(path[-1])
    dome = _dome_shell(dome_r, 0.2, 0.0, 0.008).translate((float(tip[0]), 0.0, float(tip[2]) - 0.02))
    parts = [block((x0 - base / 2, -base / 2, 0.0), (x0 + base / 2, base / 2, 0.06)), polyline_rod(path, 0.015), dome,
             cylinder((float(tip[0]), 0.0), float(tip[2]) - 0.04, float(tip[2]) + 0.01, 0.02, segments=12)]
    return Design(union(parts), "none")


def tripod_floor_lamp(p: ParamSampler) -> Design:
    """Tripod floor lamp: three splayed wooden legs meeting under a drum shade."""
    height, spread = p.uniform("height", 1.3, 1.65), p.uniform("leg_spread", 0.25, 0.4)
    bottom_r, top_r = _shade_radii(p, (0.38, 0.5))
    shade_h = p.uniform("shade_height", 0.25, 0.35)
    z_shade = height - shade_h
    apex = (0.0, 0.0, z_shade + 0.8 * shade_h + 0.004)
    parts = [_shade(bottom_r, top_r, z_shade, height)]
    for k in range(3):
        angle = np.pi / 2 + 2 * np.pi * k / 3
        parts.append(rod((spread * np.cos(angle), spread * np.sin(angle), 0.0), apex, 0.015))
    return Design(union(parts), "none")


LAMP_FAMILIES = (
    Family("table_classic", table_lamp),
    Family("floor_drum", floor_drum_lamp),
    Family("desk_arm", desk_arm_lamp),
    Family("floor_arc", arc_floor_lamp),
    Family("table_mushroom", mushroom_lamp),
    Family("floor_torchiere", torchiere_lamp),
    Family("floor_tripod", tripod_floor_lamp),
)
"""Lamp families, in the order variants cycle through them."""
