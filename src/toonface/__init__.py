"""toonface: one portrait in, an animatable 3D cartoon head out.

>>> import toonface
>>> avatar = toonface.make_avatar("portrait.jpg")      # doctest: +SKIP
>>> avatar.save("out/")                                 # doctest: +SKIP

The pipeline follows "Generating Animatable 3D Cartoon Faces from Single Portraits"
(Pan, Yang, Mu, Lai, 2023); see docs/ARCHITECTURE.md for where each stage lives.
"""
__version__ = "0.1.0"

from .avatar import Avatar  # noqa: E402
from .errors import ToonfaceError  # noqa: E402
from .io_image import load_image  # noqa: E402
from .pipeline import Options, make_avatar  # noqa: E402
from .samples import sample_portrait  # noqa: E402

__all__ = ["Avatar", "Options", "ToonfaceError", "load_image", "make_avatar", "sample_portrait", "__version__"]
