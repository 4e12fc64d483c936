"""data_synth: an independent float64 NumPy reference for fitshade.

A reference renderer of Phong/Blinn spheres (orthographic or pinhole camera,
directional or point light, with or without inverse-square falloff), spheres of
other reflectance models (Oren-Nayar, Fresnel-weighted Lambert, Cook-Torrance with
a Beckmann or GGX lobe), the degradations an image goes through (a lens's blur,
noise, sRGB, quantisation; a photograph's in `data_synth.photo`: demosaicing,
saturation, exposure, shot and read noise, JPEG, a light known roughly, a frame that
cuts the sphere), a small PNG encoder, and a dataset writer (`python -m data_synth
--out DIR`). It never imports fitshade.
"""

from .blur import gaussian_blur as gaussian_blur
from .dataset import Case as Case
from .dataset import default_cases as default_cases
from .dataset import make_case as make_case
from .dataset import write_case as write_case
from .dataset import write_dataset as write_dataset
from .degrade import add_noise as add_noise
from .degrade import quantise as quantise
from .foreign import render_foreign as render_foreign
from .png_encoder import read_chunks as read_chunks
from .png_encoder import write_png as write_png
from .reference import coverage as coverage
from .reference import interior_mask as interior_mask
from .reference import render_sphere as render_sphere
from .srgb import srgb_decode as srgb_decode
from .srgb import srgb_encode as srgb_encode
