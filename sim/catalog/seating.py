"""Chair and sofa families of the procedural CAD catalog.

Chairs: four-leg chairs with slatted, railed or panel backs, upholstered dining chairs, sled and
cantilever tube frames, swivel office chairs on a five-star base, lounge armchairs and bar chairs.
Sofas: track, rolled, tuxedo and camel-back arms, L-shaped sectionals and mid-century sofas on
splayed legs. Sizes follow furniture standards (seat height 0.40-0.48 m; bar seats 0.65-0.78 m).
Local frame: floor z = 0, centred on x = 0, the sitter faces -y. None of these is symmetric.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from sim.catalog.shapes import (
    EMBED_M,
    LEG_STYLES,
    SEGMENTS,
    Design,
    Family,
    ParamSampler,
    block,
    corner_legs,
    cushion,
    cylinder,
    ellipsoid,
    leg,
    mirrored_x,
    mirrored_xy,
    polyline_rod,
    prism_x,
    prism_y,
    prism_z,
    rod,
    rotated_copies,
    rounded_block,
    union,
)


def _arm_rests(half_width: float, y_front: float, y_back: float, z_seat: float, z_arm: float,
               post: float) -> list[m3d.Manifold]:
    """Two open arm rests: a front post and a horizontal rail on each side."""
    x = half_width - post / 2
    parts = [block((x - post / 2, y_front, z_seat - EMBED_M), (x + post / 2, y_front + post, z_arm)),
             block((x - post / 2, y_front, z_arm - post), (x + post / 2, y_back, z_arm))]
    return [mirrored for part in parts for mirrored in mirrored_x(part)]


def slat_back_chair(p: ParamSampler) -> Design:
    """Wooden four-leg chair: rear legs rise into back posts with vertical slats, rails or a panel."""
    width, depth = p.uniform("width", 0.42, 0.52), p.uniform("depth", 0.44, 0.54)
    seat_z, height = p.uniform("seat_height", 0.43, 0.48), p.uniform("height", 0.80, 0.98)
    leg_t, seat_t = p.uniform("leg_thickness", 0.03, 0.045), p.uniform("seat_thickness", 0.025, 0.05)
    style, back = p.choice("leg_style", LEG_STYLES), p.choice("back", ("slats", "rails", "panel"))
    hx, hy = width / 2 - leg_t / 2, depth / 2 - leg_t / 2
    parts = [block((-width / 2, -depth / 2, seat_z - seat_t), (width / 2, depth / 2, seat_z))]
    parts += mirrored_x(leg(style, hx, -hy, 0.0, seat_z - seat_t + EMBED_M, leg_t))
    post = block((hx - leg_t / 2, hy - leg_t / 2, 0.0), (hx + leg_t / 2, hy + leg_t / 2, height))
    parts += mirrored_x(post)
    rail_t = 0.02
    top_z = height - 0.01
    parts.append(block((-hx, hy - rail_t / 2, top_z - 0.07), (hx, hy + rail_t / 2, top_z)))
    if back == "slats":
        count = p.integer("slats", 3, 6)
        for x in np.linspace(-hx, hx, count + 2)[1:-1]:
            parts.append(block((x - 0.012, hy - 0.008, seat_z - EMBED_M), (x + 0.012, hy + 0.008, top_z - 0.06)))
    elif back == "rails":
        count = p.integer("rails", 2, 4)
        for z in np.linspace(seat_z + 0.08, top_z - 0.07, count + 1)[:-1]:
            parts.append(block((-hx, hy - rail_t / 2, z), (hx, hy + rail_t / 2, z + 0.035)))
    else:
        parts.append(block((-hx, hy - 0.012, seat_z + 0.12), (hx, hy + 0.012, top_z - 0.03)))
    if p.flag("stretchers", 0.5):
        z = p.uniform("stretcher_height", 0.12, 0.22)
        parts += mirrored_x(rod((hx, -hy, z), (hx, hy, z), 0.01))
        parts.append(rod((-hx, hy, z + 0.03), (hx, hy, z + 0.03), 0.01))
    if p.flag("arms", 0.3):
        parts += _arm_rests(width / 2, -depth / 2 + 0.02, hy, seat_z, seat_z + 0.22, 0.03)
    return Design(union(parts), "none")


def upholstered_chair(p: ParamSampler) -> Design:
    """Dining chair with a padded seat, a padded back of arched, square or shield outline, splayed rear legs."""
    width, depth = p.uniform("width", 0.44, 0.56), p.uniform("depth", 0.5, 0.6)
    seat_z, height = p.uniform("seat_height", 0.45, 0.49), p.uniform("height", 0.85, 1.02)
    outline = p.choice("back_outline", ("arched", "square", "shield"))
    leg_t = p.uniform("leg_thickness", 0.032, 0.045)
    back_y = depth / 2 - 0.05
    parts = [cushion((-width / 2, -depth / 2, seat_z - 0.08), (width / 2, back_y + 0.02, seat_z), 0.025)]
    hx = width / 2 - 0.04
    parts += mirrored_x(leg("tapered", hx, -depth / 2 + 0.05, 0.0, seat_z - 0.07, leg_t))
    parts += mirrored_x(rod((hx, back_y - 0.02, seat_z - 0.06), (hx, depth / 2 - leg_t / 2, 0.0), leg_t / 2))
    if outline == "arched":
        crest = np.linspace(np.pi, 0.0, 9)
        top = np.column_stack([width / 2 * np.cos(crest), height - 0.08 + 0.08 * np.sin(crest)])
        outline_xz = np.vstack([[[-width / 2, seat_z - 0.03]], top, [[width / 2, seat_z - 0.03]]])
    elif outline == "square":
        outline_xz = [(-width / 2, seat_z - 0.03), (-width / 2, height), (width / 2, height), (width / 2, seat_z - 0.03)]
    else:
        outline_xz = [(-0.3 * width, seat_z - 0.03), (-width / 2, height - 0.15), (-0.4 * width, height),
                      (0.4 * width, height), (width / 2, height - 0.15), (0.3 * width, seat_z - 0.03)]
    parts.append(prism_y(outline_xz, back_y, back_y + 0.06))
    return Design(union(parts), "none")



def sled_chair(p: ParamSampler) -> Design:
    """Moulded seat and tilted back shell on two bent-tube sled runners, arms optional."""
    width, depth = p.uniform("width", 0.46, 0.56), p.uniform("depth", 0.5, 0.58)
    seat_z, height = p.uniform("seat_height", 0.44, 0.48), p.uniform("height", 0.78, 0.9)
    tube = p.uniform("tube_radius", 0.008, 0.012)
    arms = p.flag("arms", 0.4)
    hx, y_front, y_rear = width / 2 - 0.03, -depth / 2 + 0.03, depth / 2 - 0.1
    back_bottom, back_top = (y_rear - 0.01, seat_z - 0.02), (depth / 2 - 0.03, height)

    def back_face_y(z: float) -> float:
        return back_bottom[0] + (z - back_bottom[1]) / (back_top[1] - back_bottom[1]) * (back_top[0] - back_bottom[0])

    path = [(hx, y_front, seat_z - 0.02), (hx, y_front, tube), (hx, y_rear, tube), (hx, y_rear, seat_z - 0.02)]
    if arms:
        arm_z = seat_z + 0.2
        path = [(hx, back_face_y(arm_z) + 0.015, arm_z), (hx, y_front, arm_z)] + path[1:]
    parts = mirrored_x(polyline_rod(path, tube))
    parts.append(rounded_block((-width / 2, -depth / 2, seat_z - 0.035), (width / 2, y_rear + 0.03, seat_z), 0.06))
    back = [back_bottom, (back_bottom[0] + 0.03, back_bottom[1]), (back_top[0] + 0.03, back_top[1]), back_top]
    parts.append(prism_x(back, -width / 2, width / 2))
    return Design(union(parts), "none")


def swivel_chair(p: ParamSampler) -> Design:
    """Office chair: five-star base on casters, gas column, padded seat and back, optional arms and headrest."""
    base_r = p.uniform("base_radius", 0.3, 0.35)
    width, depth = p.uniform("seat_width", 0.48, 0.56), p.uniform("seat_depth", 0.46, 0.52)
    seat_z, back_h = p.uniform("seat_height", 0.44, 0.52), p.uniform("back_height", 0.42, 0.7)
    caster_r, spoke_z = 0.025, 0.075
    spoke = rod((0.0, 0.0, spoke_z), (0.0, base_r - caster_r, spoke_z), 0.018)
    stem = rod((0.0, base_r - caster_r, caster_r), (0.0, base_r - caster_r, spoke_z), 0.008)
    wheel = ellipsoid((0.0, base_r - caster_r, caster_r), (0.012, caster_r, caster_r), 12)
    parts = rotated_copies(union([spoke, stem, wheel]), 5, phase=np.pi)
    parts += [cylinder((0, 0), spoke_z - 0.03, spoke_z + 0.03, 0.045),
              cylinder((0, 0), spoke_z, seat_z - 0.07, 0.026),
              block((-0.1, -0.1, seat_z - 0.095), (0.1, 0.12, seat_z - 0.065))]
    rear_y = depth / 2 - 0.02
    parts.append(cushion((-width / 2, -depth / 2, seat_z - 0.075), (width / 2, rear_y, seat_z), 0.03))
    parts.append(block((-0.03, rear_y - 0.05, seat_z - 0.09), (0.03, rear_y + 0.02, seat_z + 0.16)))
    back_w = width * p.uniform("back_width_ratio", 0.85, 1.0)
    back_top = seat_z + back_h
    parts.append(cushion((-back_w / 2, rear_y - 0.04, seat_z + 0.08), (back_w / 2, rear_y + 0.04, back_top), 0.035))
    if back_h < 0.6 and p.flag("headrest", 0.5):
        parts.append(block((-0.02, rear_y - 0.01, back_top - 0.05), (0.02, rear_y + 0.03, back_top + 0.06)))
        parts.append(cushion((-0.14, rear_y - 0.03, back_top + 0.04), (0.14, rear_y + 0.04, back_top + 0.16), 0.03))
    if p.flag("arms", 0.6):
        x = width / 2 + 0.02
        arm = [block((width / 2 - 0.08, -0.03, seat_z - 0.09), (x + 0.015, 0.03, seat_z - 0.06)),
               block((x - 0.015, -0.03, seat_z - 0.09), (x + 0.015, 0.03, seat_z + 0.21)),
               cushion((x - 0.04, -0.17, seat_z + 0.19), (x + 0.04, 0.1, seat_z + 0.23), 0.015)]
        parts += [m for part in arm for m in mirrored_x(part)]
    return Design(union(parts), "none")


def lounge_armchair(p: ParamSampler) -> Design:
    """Upholstered armchair: box, sloped or rolled arms, thick seat and back cushions, short legs."""
    width, depth = p.uniform("width", 0.72, 0.92), p.uniform("depth", 0.72, 0.88)
    height, seat_z = p.uniform("height", 0.72, 0.95), p.uniform("seat_height", 0.4, 0.45)
    arm_w, arm_z = p.uniform("arm_width", 0.1, 0.18), p.uniform("arm_height", 0.55, 0.65)
    leg_h, back_t = p.uniform("leg_height", 0.06, 0.15), p.uniform("back_thickness", 0.15, 0.22)
    arm_style = p.choice("arm_style", ("box", "sloped", "rolled"))
    inner = width / 2 - arm_w
    parts = [block((-inner - EMBED_M, -depth / 2 + 0.02, leg_h), (inner + EMBED_M, depth / 2 - back_t + EMBED_M, seat_z - 0.1)),
             cushion((-inner, -depth / 2, seat_z - 0.12), (inner, depth / 2 - back_t + 0.02, seat_z), 0.04),
             cushion((-width / 2 + arm_w / 2, depth / 2 - back_t, leg_h), (width / 2 - arm_w / 2, depth / 2, height), 0.04)]
    parts += mirrored_x(_upholstered_arm(arm_style, inner - EMBED_M, width / 2, -depth / 2, depth / 2 - 0.02,
                                         leg_h, arm_z))
    parts += corner_legs("tapered", width / 2 - 0.05, depth / 2 - 0.05, 0.0, leg_h + EMBED_M, 0.04)
    return Design(union(parts), "none")


def _upholstered_arm(style: str, x0: float, x1: float, y0: float, y1: float, z0: float,
                     z1: float) -> m3d.Manifold:
    """One padded arm between x0 and x1 (the +x side): a box, a front-sloped box, or a rolled top."""
    if style == "box":
        return cushion((x0, y0, z0), (x1, y1, z1), 0.03)
    if style == "sloped":
        return prism_x([(y0, z0), (y1, z0), (y1, z1 + 0.05), (y0, z1 - 0.08)], x0, x1)
    if style == "rolled":
        roll_r = 0.6 * (x1 - x0)
        centre = (x0 + x1) / 2
        return union([cushion((x0, y0, z0), (x1, y1, z1 - roll_r), 0.02),
                      rod((centre, y0, z1 - roll_r), (centre, y1, z1 - roll_r), roll_r, SEGMENTS)])
    raise ValueError(f"arm style: expected box, sloped or rolled, got {style!r}")


def cantilever_chair(p: ParamSampler) -> Design:
    """Bauhaus cantilever: one bent tube per side (floor runner, front bend, seat rail, back post)."""
    width, depth = p.uniform("width", 0.44, 0.52), p.uniform("depth", 0.52, 0.6)
    seat_z, height = p.uniform("seat_height", 0.44, 0.47), p.uniform("height", 0.8, 0.9)
    tube = p.uniform("tube_radius", 0.01, 0.013)
    back = p.choice("back", ("low_pad", "full_pad"))
    hx, y_front, y_rear = width / 2 - tube, -depth / 2 + 0.05, depth / 2 - 0.06
    rail_z, top = seat_z - 0.03, (depth / 2 - tube, height)
    path = [(hx, y_rear, tube), (hx, y_front - 0.04, tube), (hx, y_front, rail_z), (hx, y_rear - 0.03, rail_z),
            (hx, top[0], top[1])]
    parts = mirrored_x(polyline_rod(path, tube))
    parts.append(rod((-hx, y_rear, tube), (hx, y_rear, tube), tube))
    parts.append(cushion((-hx - tube, y_front - 0.03, rail_z - 0.005), (hx + tube, y_rear, seat_z + 0.015), 0.015))

    def post_y(z: float) -> float:
        return (y_rear - 0.03) + (z - rail_z) / (top[1] - rail_z) * (top[0] - (y_rear - 0.03))

    z_low = seat_z + (0.18 if back == "low_pad" else 0.08)
    z_high = height - 0.02
    pad = [(post_y(z_low) - 0.02, z_low), (post_y(z_low) + 0.015, z_low), (post_y(z_high) + 0.015, z_high),
           (post_y(z_high) - 0.02, z_high)]
    parts.append(prism_x(pad, -hx - tube, hx + tube))
    if p.flag("arms", 0.4):
        arm_z = seat_z + 0.2
        arm = polyline_rod([(hx, y_front + 0.02, rail_z), (hx, y_front - 0.02, arm_z), (hx, post_y(arm_z), arm_z)], tube)
        parts += mirrored_x(arm)
    return Design(union(parts), "none")


def bar_chair(p: ParamSampler) -> Design:
    """Bar chair: high round or square seat on four splayed legs with a footrest ring and a curved low back."""
    seat_z, seat_w = p.uniform("seat_height", 0.64, 0.78), p.uniform("seat_width", 0.36, 0.44)
    seat_shape = p.choice("seat_shape", ("round", "square"))
    back_h, splay = p.uniform("back_height", 0.2, 0.34), p.uniform("leg_splay", 0.03, 0.07)
    seat_t, leg_r = 0.045, 0.014
    top_a = seat_w / 2 * 0.62
    foot_a = top_a + splay
    ring_z = p.uniform("footrest_height", 0.24, 0.32)
    parts = mirrored_xy(rod((top_a, top_a, seat_z - seat_t / 2), (foot_a, foot_a, 0.0), leg_r))
    ring_a = foot_a - (foot_a - top_a) * ring_z / (seat_z - seat_t / 2)
    corners = [(ring_a, ring_a), (-ring_a, ring_a), (-ring_a, -ring_a), (ring_a, -ring_a)]
    parts += [rod((*a, ring_z), (*b, ring_z), 0.01) for a, b in zip(corners, corners[1:] + corners[:1], strict=True)]
    if seat_shape == "round":
        parts.append(cylinder((0, 0), seat_z - seat_t, seat_z, seat_w / 2, segments=SEGMENTS + 8))
    else:
        parts.append(rounded_block((-seat_w / 2, -seat_w / 2, seat_z - seat_t), (seat_w / 2, seat_w / 2, seat_z), 0.04))
    band_r = seat_w / 2 - 0.01
    angles = np.linspace(np.radians(35), np.radians(145), 10)
    outer = np.column_stack([(band_r + 0.015) * np.cos(angles), (band_r + 0.015) * np.sin(angles)])
    inner = np.column_stack([(band_r - 0.015) * np.cos(angles[::-1]), (band_r - 0.015) * np.sin(angles[::-1])])
    back_top = seat_z + back_h
    parts.append(prism_z(np.vstack([outer, inner]), back_top - 0.07, back_top))
    for angle in (np.radians(60), np.radians(120)):
        x, y = band_r * np.cos(angle), band_r * np.sin(angle)
        parts.append(rod((x, y, seat_z - 0.02), (x, y, back_top - 0.03), 0.011))
    return Design(union(parts), "none")


CHAIR_FAMILIES = (
    Family("slat_back", slat_back_chair),
    Family("swivel_office", swivel_chair),
    Family("upholstered_dining", upholstered_chair),
    Family("sled_base", sled_chair),
    Family("lounge_armchair", lounge_armchair),
    Family("cantilever", cantilever_chair),
    Family("bar_chair", bar_chair),
)
"""Chair families, in the order variants cycle through them."""


class _SofaBody:
    """The shared proportions of a sofa drawn from the sampler (m)."""

    def __init__(self, p: ParamSampler, width_range: tuple[float, float] = (1.5, 2.3)):
        self.width = p.uniform("width", *width_range)
        self.depth = p.uniform("depth", 0.82, 1.0)
        self.height = p.uniform("height", 0.74, 0.92)
        self.seat_z = p.uniform("seat_height", 0.42, 0.46)
        self.back_t = p.uniform("back_thickness", 0.16, 0.24)
        self.arm_w = p.uniform("arm_width", 0.12, 0.24)
        self.arm_z = p.uniform("arm_height", 0.56, 0.66)
        self.leg_h = p.uniform("leg_height", 0.05, 0.14)
        self.seats = p.integer("seat_cushions", 1 if self.width < 1.7 else 2, 3)
        self.back_cushions = p.flag("back_cushions", 0.6)

    def seat_and_back(self, x0: float, x1: float, y_front: float,
                      back_outline_xz: np.ndarray | None = None) -> list[m3d.Manifold]:
        """Deck, seat cushions, back frame (rectangular or the given front outline) and back cushions."""
        rear = self.depth / 2
        seat_rear = rear - self.back_t - (0.12 if self.back_cushions else 0.0)
        parts = [block((x0 - EMBED_M, y_front + 0.02, self.leg_h), (x1 + EMBED_M, rear - self.back_t + EMBED_M, self.seat_z - 0.11))]
        parts += _cushion_row(x0, x1, y_front, seat_rear + 0.01, self.seat_z - 0.13, self.seat_z, self.seats, 0.04)
        if back_outline_xz is None:
            parts.append(cushion((x0 - EMBED_M, rear - self.back_t, self.leg_h), (x1 + EMBED_M, rear, self.height), 0.03))
        else:
            parts.append(prism_y(back_outline_xz, rear - self.back_t, rear))
        if self.back_cushions:
            parts += _cushion_row(x0, x1, seat_rear - 0.02, rear - self.back_t + 0.02, self.seat_z - 0.02,
                                  min(self.height, self.seat_z + 0.42) - 0.03, self.seats, 0.05)
        return parts


def _cushion_row(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float, count: int,
                 radius: float) -> list[m3d.Manifold]:
    """``count`` equal cushions side by side between x0 and x1, 1 cm apart."""
    edges = np.linspace(x0, x1, count + 1)
    gap = 0.005 if count > 1 else 0.0
    return [cushion((a + gap, y0, z0), (b - gap, y1, z1), radius) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _sofa_arms(body: _SofaBody, style: str, y_front: float, top_z: float) -> list[m3d.Manifold]:
    inner = body.width / 2 - body.arm_w
    return mirrored_x(_upholstered_arm(style, inner - EMBED_M, body.width / 2, y_front, body.depth / 2 - 0.02,
                                       body.leg_h, top_z))


def track_arm_sofa(p: ParamSampler) -> Design:
    """Modern sofa: square track arms, separate seat and back cushions, short square or tapered legs."""
    body = _SofaBody(p)
    inner = body.width / 2 - body.arm_w
    parts = body.seat_and_back(-inner, inner, -body.depth / 2)
    parts += _sofa_arms(body, "box", -body.depth / 2, body.arm_z)
    style = p.choice("leg_style", ("square", "tapered"))
    parts += corner_legs(style, body.width / 2 - 0.05, body.depth / 2 - 0.05, 0.0, body.leg_h + EMBED_M, 0.05)
    if body.width > 1.9:
        parts += mirrored_x(leg(style, 0.0, body.depth / 2 - 0.05, 0.0, body.leg_h + EMBED_M, 0.05))
    return Design(union(parts), "none")


def rolled_arm_sofa(p: ParamSampler) -> Design:
    """Traditional sofa: rolled arms and a skirt down to the floor."""
    body = _SofaBody(p)
    inner = body.width / 2 - body.arm_w
    parts = body.seat_and_back(-inner, inner, -body.depth / 2 + 0.03)
    parts += _sofa_arms(body, "rolled", -body.depth / 2, body.arm_z)
    parts.append(block((-body.width / 2 + 0.02, -body.depth / 2 + 0.02, 0.0),
                       (body.width / 2 - 0.02, body.depth / 2 - 0.02, body.leg_h + EMBED_M)))
    return Design(union(parts), "none")


def tuxedo_sofa(p: ParamSampler) -> Design:
    """Tuxedo sofa: arms as high as the back, one long bench cushion, block feet."""
    body = _SofaBody(p)
    body.seats = 1
    inner = body.width / 2 - body.arm_w
    parts = body.seat_and_back(-inner, inner, -body.depth / 2)
    parts += _sofa_arms(body, "box", -body.depth / 2, body.height)
    parts += corner_legs("square", body.width / 2 - 0.04, body.depth / 2 - 0.04, 0.0, body.leg_h + EMBED_M, 0.07)
    return Design(union(parts), "none")


def sectional_sofa(p: ParamSampler) -> Design:
    """L-shaped sectional: a chaise longue extends forward on the left or right end."""
    body = _SofaBody(p, width_range=(2.1, 2.8))
    side = 1.0 if p.choice("chaise_side", ("left", "right")) == "right" else -1.0
    chaise_w, chaise_extra = p.uniform("chaise_width", 0.7, 0.9), p.uniform("chaise_extra_depth", 0.55, 0.8)
    inner = body.width / 2 - body.arm_w
    y_front = -body.depth / 2
    parts = body.seat_and_back(-inner, inner, y_front)
    x_lo, x_hi = sorted((side * inner, side * (inner - chaise_w)))
    y_chaise = y_front - chaise_extra
    parts.append(block((x_lo, y_chaise + 0.02, body.leg_h), (x_hi, y_front + 0.05, body.seat_z - 0.11)))
    parts.append(cushion((x_lo, y_chaise, body.seat_z - 0.13), (x_hi, y_front + 0.03, body.seat_z), 0.04))
    arm_x0, arm_x1 = sorted((side * (inner - EMBED_M), side * body.width / 2))
    parts.append(cushion((arm_x0, y_chaise, body.leg_h), (arm_x1, body.depth / 2 - 0.02, body.arm_z), 0.03))
    other = -side
    arm_x0, arm_x1 = sorted((other * (inner - EMBED_M), other * body.width / 2))
    parts.append(cushion((arm_x0, y_front, body.leg_h), (arm_x1, body.depth / 2 - 0.02, body.arm_z), 0.03))
    for x in (-body.width / 2 + 0.05, body.width / 2 - 0.05):
        parts.append(leg("square", x, body.depth / 2 - 0.05, 0.0, body.leg_h + EMBED_M, 0.05))
        front_y = y_chaise + 0.05 if x * side > 0 else y_front + 0.05
        parts.append(leg("square", x, front_y, 0.0, body.leg_h + EMBED_M, 0.05))
    parts.append(leg("square", side * (inner - chaise_w), y_chaise + 0.05, 0.0, body.leg_h + EMBED_M, 0.05))
    return Design(union(parts), "none")


def mid_century_sofa(p: ParamSampler) -> Design:
    """Mid-century sofa: slim slab arms, thin deck, tufted back, splayed round legs."""
    body = _SofaBody(p)
    body.arm_w = p.uniform("slab_arm_width", 0.04, 0.07)
    inner = body.width / 2 - body.arm_w
    parts = body.seat_and_back(-inner, inner, -body.depth / 2 + 0.02)
    parts += mirrored_x(block((inner - EMBED_M, -body.depth / 2 + 0.04, body.leg_h), (body.width / 2, body.depth / 2 - 0.02, body.arm_z)))
    splay = p.uniform("leg_splay", 0.03, 0.06)
    top = (body.width / 2 - 0.1, body.depth / 2 - 0.1, body.leg_h + EMBED_M)
    parts += mirrored_xy(rod(top, (top[0] + splay, top[1] + splay, 0.0), 0.016))
    return Design(union(parts), "none")


def camelback_sofa(p: ParamSampler) -> Design:
    """Camel-back sofa: a back that rises to a hump in the middle, low rolled arms, turned legs."""
    body = _SofaBody(p)
    body.back_cushions = False
    inner = body.width / 2 - body.arm_w
    hump = p.uniform("hump_height", 0.08, 0.16)
    xs = np.linspace(-inner - EMBED_M, inner + EMBED_M, 13)
    crest = body.height - hump + hump * np.cos(np.pi * xs / (2 * inner)) ** 2
    outline = np.vstack([[[xs[0], body.leg_h]], np.column_stack([xs, crest]), [[xs[-1], body.leg_h]]])
    parts = body.seat_and_back(-inner, inner, -body.depth / 2, back_outline_xz=outline)
    parts += _sofa_arms(body, "rolled", -body.depth / 2, body.arm_z - 0.04)
    parts += corner_legs("round", body.width / 2 - 0.06, body.depth / 2 - 0.06, 0.0, body.leg_h + EMBED_M, 0.05)
    return Design(union(parts), "none")


SOFA_FAMILIES = (
    Family("track_arm", track_arm_sofa),
    Family("rolled_arm", rolled_arm_sofa),
    Family("sectional_l", sectional_sofa),
    Family("tuxedo", tuxedo_sofa),
    Family("mid_century", mid_century_sofa),
    Family("camelback", camelback_sofa),
)
"""Sofa families, in the order variants cycle through them."""
