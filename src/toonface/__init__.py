"""toonface: one portrait in, an animatable 3D cartoon head out.

>>> import toonface
>>> avatar = toonface.make_avatar("portrait.jpg")      # doctest: +SKIP
>>> avatar.save("out/")                                 # doctest: +SKIP
>>> summary = toonface.batch("photos/", "avatars/")     # doctest: +SKIP

The pipeline follows "Generating Animatable 3D Cartoon Faces from Single Portraits"
(Pan, Yang, Mu, Lai, 2023); see docs/ARCHITECTURE.md for where each stage lives.
"""
from toonface.apps.batch import BatchSummary, batch
from toonface.avatar import Avatar
from toonface.errors import ToonfaceError
from toonface.io.image import load_image
from toonface.io.samples import sample_portrait
from toonface.pipeline import Options, make_avatar
from toonface.version import __version__

__all__ = ["Avatar", "Options", "ToonfaceError", "load_image", "make_avatar", "sample_portrait", "__version__",
           "batch", "BatchSummary"]
