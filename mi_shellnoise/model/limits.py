"""Accepted ranges of the numbers a scene gives the model (docs/MODEL.md s9): beyond them a product or an inverse overflows in the float32 renderers (a background of
1e308, a mass of 1e308, a sigma of 1e-170, a translation of 1e308), so they are refused at load
with the range in the message instead of rendering inf or NaN."""

MAX_COORD = 1e9          # positions, offsets, translations, heights, sizes (scene units)
MAX_RADIANCE = 1e6       # background, light irradiance / intensity, colours and tints
MAX_MASS = 1e6           # a Gaussian's mass (integral of extinction)
SCALE_RANGE = (1e-9, 1e9)    # a Gaussian's sigma (or exactly 0: a sheet)
MAX_WEIGHT = 1e6         # |impulse weight|
MAX_VALUE = 1e9          # |a field value|, grid bounds, wind parameters
