"""The fixed colour scale of the head's distance heat map (mm -> colour), numpy only.

One scale for every picture (the software ``animation.gif``, the Blender scene, the report), so a
colour always means the same distance:

==========  ===============  =============================================
distance    colour           reading
==========  ===============  =============================================
< 10 mm     red              contact or near contact
10-25 mm    red -> orange
25-50 mm    orange -> yellow
50-100 mm   yellow -> green
100-150 mm  green -> teal
150-200 mm  teal -> light blue
200-250 mm  light blue -> blue
>= 250 mm   blue             far
==========  ===============  =============================================

It reaches 250 mm because a frontal test's head-to-steering-wheel clearance behind an airbag is
100-250 mm: a closest approach there must still show which side of the head leads. The colour
bar gives each tick interval the same height (:func:`heat_bar_position`), so the 0-10 mm red band
is as readable as the 200-250 mm one.

Colours are sRGB (display) values in 0..1; :func:`srgb_to_linear` gives Blender's linear
colour-attribute values. The Blender add-on vendors this module.
"""

import numpy as np

#: Stops of the scale: distance (mm) and sRGB colour; flat below the first and above the last.
HEAT_STOPS_MM = (0.0, 10.0, 25.0, 50.0, 100.0, 150.0, 200.0, 250.0)
HEAT_STOPS_RGB = ((0.80, 0.05, 0.05), (0.85, 0.10, 0.05), (1.00, 0.55, 0.05), (1.00, 0.90, 0.25),
                  (0.60, 0.85, 0.40), (0.30, 0.75, 0.70), (0.45, 0.62, 0.95), (0.17, 0.22, 0.62))
#: Tick labels of the colour bar (mm); the last is "far" (>= it).
HEAT_TICKS_MM = (0, 10, 25, 50, 100, 150, 200, 250)


def heat_bar_position(distance_mm):
    """Position (0 at 0 mm, 1 at the last tick, linear between ticks) of distances on the colour bar."""
    ticks = np.asarray(HEAT_TICKS_MM, dtype=np.float64)
    return np.interp(np.asarray(distance_mm, dtype=np.float64), ticks, np.linspace(0.0, 1.0, len(ticks)))


def heat_bar_distance(position):
    """Inverse of :func:`heat_bar_position` on 0..1 (mm); beyond 1, the last tick's distance."""
    ticks = np.asarray(HEAT_TICKS_MM, dtype=np.float64)
    return np.interp(np.asarray(position, dtype=np.float64), np.linspace(0.0, 1.0, len(ticks)), ticks)


def heat_rgb(distance_mm):
    """sRGB colour (..., 3) in 0..1 of distances (mm); NaN -> grey."""
    d = np.asarray(distance_mm, dtype=np.float64)
    stops = np.asarray(HEAT_STOPS_MM)
    rgb = np.asarray(HEAT_STOPS_RGB)
    dc = np.nan_to_num(d, nan=0.0)
    out = np.stack([np.interp(dc, stops, rgb[:, k]) for k in range(3)], axis=-1)
    out[np.isnan(d)] = 0.5
    return out


def srgb_to_linear(rgb):
    """sRGB (0..1) -> linear light (the IEC 61966-2-1 curve)."""
    c = np.asarray(rgb, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
