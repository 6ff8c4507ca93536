"""Templates by name: ``NAME`` or ``NAME:ARGUMENT`` (``builtin``, ``ict:PATH``).  One line a
template."""
from __future__ import annotations

from toonface.errors import TemplateError
from toonface.templates.base import Template
from toonface.templates.builtin.template import BuiltinTemplate
from toonface.templates.ict.template import IctTemplate

# name -> (loader taking the text after "NAME:", whether that argument is required, help)
TEMPLATES = {
    "builtin": (BuiltinTemplate.load, False, "MediaPipe's canonical face mesh (the paper's face-only model)"),
    "ict": (IctTemplate.load, True, "ICT-FaceKit full head, PATH = your ICT-FaceKit checkout"),
}


def available() -> str:
    return ", ".join(f"{n}:PATH" if needs else n for n, (_, needs, _) in TEMPLATES.items())


def get_template(spec: str) -> Template:
    """The template named by ``spec`` (each loader keeps its model in memory, so the
    factorisations cached per model are reused)."""
    name, sep, argument = spec.partition(":")
    entry = TEMPLATES.get(name)
    if entry is None or (entry[1] and not argument) or (not entry[1] and sep):
        raise TemplateError(f"{spec}: unknown template (available: {available()})")
    return entry[0](argument)
