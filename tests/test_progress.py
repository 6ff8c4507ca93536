"""The one progress helper every command uses (apps/progress.py)."""
import io

from toonface.apps.progress import Progress


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_disabled_progress_prints_nothing():
    out = io.StringIO()
    p = Progress(False, out)
    p("coarse", 5, 9)
    p.note("hello")
    p.count("animate", 3, 10, 30.0)
    p.close()
    assert out.getvalue() == ""


def test_stages_and_notes_are_lines():
    out = io.StringIO()
    p = Progress(True, out)
    p("coarse", 5, 9)
    p("measuring", 0, 0)
    p.note("a note")
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("[5/9] coarse") and lines[0].endswith("s")
    assert lines[1].startswith("[+] measuring")
    assert lines[2] == "a note"


def test_count_redraws_one_line_on_a_terminal_and_ends_it():
    out = Tty()
    p = Progress(True, out, width=10)
    p.count("animate", 10, 10, 25.0)
    p.note("done")
    text = out.getvalue()
    assert text.startswith("\ranimate [##########] 10/10   25.0 fps  ETA    0s\n")
    assert text.endswith("done\n")


def test_count_off_a_terminal_is_rate_limited_lines():
    out = io.StringIO()
    p = Progress(True, out, width=4)
    for done in range(1, 6):
        p.count("animate", done, 5, 10.0)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("animate [") and lines[-1].startswith("animate [####] 5/5")
    assert len(lines) == 2     # the first, then the final one (the others fall inside 2 s)
