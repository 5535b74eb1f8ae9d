"""Surface materials: lidar reflectance (850 nm), retro-reflective gain, drop tendency and camera colour."""

from __future__ import annotations

import numpy as np

# Material ids.
(
    ASPHALT,
    PAINT,
    SIDEWALK,
    GRASS,
    CURB,
    GUARDRAIL,
    BARRIER,
    WALL,
    FACADE,
    POLE,
    TRUNK,
    FOLIAGE,
    BODY,
    GLASS,
    PLATE,
    SIGN,
    STUD,
    TAILLIGHT,
    MARKING,
    HEADLAMP,
    WET_ASPHALT,
) = range(21)
NUM_MATERIALS = 21

# Lambertian reflectance at 850 nm (calibrated so that asphalt reads < 10 and paint >= 30 within 30 m; the
# absolute values are not sourced, docs/sim.md).
RHO = np.array(
    [  # indexed by material id, in the order above
        0.09,  # ASPHALT
        0.55,  # PAINT
        0.22,  # SIDEWALK
        0.35,  # GRASS
        0.3,  # CURB
        0.45,  # GUARDRAIL
        0.3,  # BARRIER
        0.3,  # WALL
        0.3,  # FACADE
        0.35,  # POLE
        0.25,  # TRUNK
        0.45,  # FOLIAGE
        0.4,  # BODY
        0.05,  # GLASS
        0.6,  # PLATE
        0.6,  # SIGN
        0.5,  # STUD
        0.4,  # TAILLIGHT
        0.55,  # MARKING
        0.5,  # HEADLAMP
        0.045,  # WET_ASPHALT
    ]
)
assert RHO.shape == (NUM_MATERIALS,)
# Retro-reflective part (relative units, nearly independent of incidence).
RETRO = np.zeros(NUM_MATERIALS)
RETRO[PAINT] = 3.0
RETRO[MARKING] = 2.6
RETRO[PLATE] = 12.0
RETRO[SIGN] = 15.0
RETRO[STUD] = 20.0
RETRO[TAILLIGHT] = 6.0
RETRO[HEADLAMP] = 6.0
RETRO[GUARDRAIL] = 0.6  # reflector buttons on the rail
# Extra drop probability (glass is specular and transmits, foliage porous, wet asphalt partly specular).
DROP = np.zeros(NUM_MATERIALS)
DROP[GLASS] = 0.85
DROP[FOLIAGE] = 0.25
DROP[WET_ASPHALT] = 0.35

# Written intensity (range-normalised, see klane.sim.lidar) of each material at the reference incidence: the
# median of its points before texture. Calibrated to real K-Lane frames (counted on the published
# devkit's screenshots with the labelling tool's bands <10 grey, 10-30 red, >=30 green): asphalt about 3, lane
# paint mostly 10-30 (median about 22), guard rails and barriers mostly 10-30, retro-reflectors (plates, signs,
# studs) above 30. Absolute reflectances at 850 nm are not sourced (docs/sim.md).
INTENSITY = np.array(
    [  # indexed by material id
        3.0,  # ASPHALT
        28.0,  # PAINT (times the line's wear factor 0.45-1)
        4.0,  # SIDEWALK (concrete reads a little brighter than asphalt: Remote Sens. 2022, 14(17):4393)
        4.5,  # GRASS
        5.0,  # CURB
        15.0,  # GUARDRAIL
        10.0,  # BARRIER (concrete; its lower 0.35 m falls in the ground slice)
        6.0,  # WALL
        6.0,  # FACADE
        11.0,  # POLE
        6.0,  # TRUNK
        7.0,  # FOLIAGE
        12.0,  # BODY (times the vehicle's rho / 0.4)
        3.0,  # GLASS
        90.0,  # PLATE
        110.0,  # SIGN
        60.0,  # STUD
        40.0,  # TAILLIGHT
        24.0,  # MARKING (times the wear factor)
        40.0,  # HEADLAMP
        1.6,  # WET_ASPHALT
    ]
)
assert INTENSITY.shape == (NUM_MATERIALS,)
# Log-normal point-to-point spread (texture, speckle) of the written intensity.
TEXTURE_SIGMA = np.full(NUM_MATERIALS, 0.35)
TEXTURE_SIGMA[ASPHALT] = 0.45
TEXTURE_SIGMA[WET_ASPHALT] = 0.5
TEXTURE_SIGMA[SIDEWALK] = 0.4
TEXTURE_SIGMA[GRASS] = 0.5
TEXTURE_SIGMA[FOLIAGE] = 0.5
TEXTURE_SIGMA[BARRIER] = 0.25
TEXTURE_SIGMA[GUARDRAIL] = 0.3

# Camera colours (RGB in [0, 1]), daylight albedo.
COLOUR = np.zeros((NUM_MATERIALS, 3))
COLOUR[ASPHALT] = (0.27, 0.27, 0.28)
COLOUR[PAINT] = (0.85, 0.85, 0.82)
COLOUR[SIDEWALK] = (0.55, 0.52, 0.5)
COLOUR[GRASS] = (0.28, 0.38, 0.2)
COLOUR[CURB] = (0.62, 0.62, 0.6)
COLOUR[GUARDRAIL] = (0.7, 0.72, 0.74)
COLOUR[BARRIER] = (0.62, 0.6, 0.56)
COLOUR[WALL] = (0.5, 0.55, 0.5)
COLOUR[FACADE] = (0.6, 0.58, 0.55)
COLOUR[POLE] = (0.45, 0.45, 0.47)
COLOUR[TRUNK] = (0.3, 0.22, 0.15)
COLOUR[FOLIAGE] = (0.2, 0.35, 0.15)
COLOUR[BODY] = (0.5, 0.5, 0.5)
COLOUR[GLASS] = (0.08, 0.09, 0.11)
COLOUR[PLATE] = (0.9, 0.9, 0.9)
COLOUR[SIGN] = (0.1, 0.35, 0.75)
COLOUR[STUD] = (0.9, 0.85, 0.5)
COLOUR[TAILLIGHT] = (0.7, 0.05, 0.05)
COLOUR[MARKING] = (0.85, 0.85, 0.82)
COLOUR[HEADLAMP] = (0.85, 0.85, 0.8)
COLOUR[WET_ASPHALT] = (0.21, 0.21, 0.23)
WET_PAINT_FACTOR = 0.35  # water over the beads kills most of the retro-reflection (docs/sim.md)
YELLOW_PAINT = np.array([0.85, 0.68, 0.15])
