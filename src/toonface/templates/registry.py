"""Templates by name: ``NAME`` or ``NAME:ARGUMENT`` (``builtin``, ``ict:PATH``, ``makehuman``,
``makehuman:full``).  One line a template.  A body kind (``--body``, ``Options.body``) is the
argument of the templates in :data:`BODY_TEMPLATES` (:func:`template_spec` combines the two)."""
from __future__ import annotations

from toonface.errors import TemplateError
from toonface.templates.base import Template
from toonface.templates.builtin.template import BuiltinTemplate
from toonface.templates.ict.template import IctTemplate
from toonface.templates.makehuman.template import KINDS as MAKEHUMAN_KINDS, MakeHumanTemplate

# name -> (loader taking the text after "NAME:", whether that argument is required (True), not
# allowed (False) or optional (None), help)
TEMPLATES = {
    "builtin": (BuiltinTemplate.load, False, "MediaPipe's canonical face mesh (the paper's face-only model)"),
    "ict": (IctTemplate.load, True, "ICT-FaceKit full head, PATH = your ICT-FaceKit checkout"),
    "makehuman": (MakeHumanTemplate.load, None, "MakeHuman CC0 head and body, KIND = bust (default), head or full"),
}

# what `make` uses without --template: MakeHuman's bust (a whole head, neck and shoulders with a
# Mixamo skeleton); chosen over the built-in face mask once its alignment matched the built-in's
# (docs/EVALUATION.md: within 0.02 NME points) at a lower make time (bench/README.md)
DEFAULT_TEMPLATE = "makehuman"

# templates whose ARGUMENT is a body kind, and the kinds
BODY_TEMPLATES = {"makehuman": MAKEHUMAN_KINDS}


def template_spec(template: str, body: str | None) -> str:
    """``template`` with ``body`` (None: the template's default) as its argument:
    ``("makehuman", "full")`` -> ``"makehuman:full"``.  A template that takes no body, or a
    spec that already names another one, is a TemplateError naming ``--body``."""
    if body is None:
        return template
    name, sep, argument = template.partition(":")
    kinds = BODY_TEMPLATES.get(name)
    if kinds is None:
        takes = ", ".join(BODY_TEMPLATES)
        raise TemplateError(f"--body {body}: template {name!r} takes no body (only {takes} does)")
    if body not in kinds:
        raise TemplateError(f"--body {body}: unknown body kind (one of {', '.join(kinds)})")
    if sep and argument != body:
        raise TemplateError(f"--body {body} contradicts --template {template}")
    return f"{name}:{body}"


def available() -> str:
    return ", ".join(f"{n}:PATH" if needs else f"{n}[:KIND]" if needs is None else n
                     for n, (_, needs, _) in TEMPLATES.items())


def get_template(spec: str) -> Template:
    """The template named by ``spec`` (each loader keeps its model in memory, so the
    factorisations cached per model are reused)."""
    name, sep, argument = spec.partition(":")
    entry = TEMPLATES.get(name)
    if entry is None or (entry[1] and not argument) or (entry[1] is False and sep):
        raise TemplateError(f"{spec}: unknown template (available: {available()})")
    return entry[0](argument)
