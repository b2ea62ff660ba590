"""Docs never name what does not exist: every ``torchrl_multicalf.*`` name and every repository path they mention."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted(
    [
        ROOT / "README.md",
        *(ROOT / "docs").glob("*.md"),
        *(ROOT / "docs" / "results").glob("*.md"),
        *(ROOT / "docs" / "tutorials").glob("*.py"),
        *(ROOT / "docs").glob("*.rst"),
        *(ROOT / "docs" / "api").glob("*.rst"),
    ]
)
NAME = re.compile(r"\b(?:torchrl_multicalf|studies)(?:\.[A-Za-z_]\w*)+")
# a path inside the repository: one of its top-level folders, then path characters (no placeholders)
PATH = re.compile(
    r"(?<![\w/.-])(?:scripts|studies|tests|docs|conf|checkpoints|benchmarks|torchrl_multicalf)/[\w./*-]*[\w*]"
)


def resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


GENERATED = ("docs/_build",)  # what the documentation build writes
GYM_ID = re.compile(r"-v\d+$")  # torchrl_multicalf/CartPoleSwingUp-v0 is a Gymnasium id, not a path


def exists(path: str) -> bool:
    path = path.rstrip(".")
    if path.startswith(GENERATED) or GYM_ID.search(path):
        return True
    if "*" in path:
        return any(ROOT.glob(path))
    return (ROOT / path).exists()


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_named_objects_exist(doc):
    text = doc.read_text()
    missing = sorted({n for n in NAME.findall(text) if not resolves(n.rstrip("."))})
    assert missing == []


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_named_paths_exist(doc):
    text = doc.read_text()
    missing = sorted({p for p in PATH.findall(text) if not exists(p)})
    assert missing == []


def test_the_checks_catch_the_stale_names_of_issue_30():
    assert not resolves("torchrl_multicalf.controllers.lqr.LQRCertificate")
    assert resolves("torchrl_multicalf.controllers.lqr_certificate.LQRCertificate")
    assert not exists("tests/modules/test_lqr.py") and exists("tests/controllers/test_lqr.py")
    assert PATH.findall("see `tests/modules/test_lqr.py::test_x` and outputs/td3/<date>/td3.pt.") == [
        "tests/modules/test_lqr.py"
    ]


def section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start : end if end != -1 else len(text)]


def test_concepts_names_the_non_finite_handling_among_the_differences_from_the_authors_code():
    differences = section((ROOT / "docs" / "concepts.md").read_text(), "## Differences from the authors' research code")
    assert "no handling of non-finite critic values" in differences
    assert "`nonfinite` diagnostic" in differences


def test_relative_is_not_called_the_papers_rule():
    text = (ROOT / "docs" / "results" / "when_it_pays.md").read_text()
    setting = text[text.index("**Multi-CALF setting**") :].split("\n\n")[0]
    assert "(the paper's)" not in setting
    assert "equals the paper's printed ratio `d / v†` only\nwhere `v† > 0`" in setting


MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|root|home|tmp)/")
SHIPPED_TEXT = (".md", ".json", ".csv", ".yaml", ".log", ".txt")


def test_shipped_results_name_no_machine_paths():
    # the result and benchmark files are records of runs: they name files from the repository, not from the machine
    found = [
        p.relative_to(ROOT).as_posix()
        for folder in ("docs/results", "benchmarks/results")
        for p in sorted((ROOT / folder).rglob("*"))
        if p.suffix in SHIPPED_TEXT and MACHINE_PATH.search(p.read_text(errors="replace"))
    ]
    assert found == []
    assert MACHINE_PATH.search("agents.base=/work/exp4/checkpoints/td3.pt") and not MACHINE_PATH.search("a/work/b")


RESULT_PAGES = sorted((ROOT / "docs" / "results").glob("*.md"))


def opening(text: str) -> str:
    """A page's opening: what comes after its title and before its first ``##`` section, or that first section
    (its title line included) when nothing stands before it."""
    body = text.split("\n", 1)[1] if text.startswith("# ") else text
    head, *rest = body.split("\n## ", 1)
    if head.strip() or not rest:
        return head
    return "## " + rest[0].split("\n## ", 1)[0]


@pytest.mark.parametrize("page", RESULT_PAGES, ids=lambda p: p.name)
def test_result_pages_open_with_their_answer(page):
    # the first screen a reader sees is prose, not a command or a registration: the opening holds no code block and
    # at least a few sentences, and the first section is not the registration
    head = opening(page.read_text())
    if head.startswith("## "):
        assert "registration" not in head.splitlines()[0].lower(), f"{page.name} opens with its registration"
    assert "```" not in head.split("{include}")[0], f"{page.name} opens with a code block"
    prose = " ".join(line for line in head.splitlines() if line and not line.startswith(("|", "!", "<!--", "```")))
    assert len(prose) >= 200, f"{page.name} opens with {len(prose)} characters of prose"


def test_the_opening_check_catches_a_command_first():
    assert "```" in opening("# Hopper\n\nThe main job:\n\n```bash\npython scripts/evaluate.py\n```\n\n## Results\n")


@pytest.mark.parametrize("tutorial", sorted((ROOT / "docs" / "tutorials").glob("tutorial_*.py")), ids=lambda p: p.stem)
def test_every_tutorial_has_its_own_thumbnail(tutorial):
    # sphinx-gallery shows a placeholder for a tutorial that draws no figure: each names a result figure instead
    match = re.search(r'^# sphinx_gallery_thumbnail_path = "(.+)"$', tutorial.read_text(), re.MULTILINE)
    assert match is not None and (ROOT / "docs" / match.group(1)).is_file()


def test_math_renders_offline():
    # the site serves its own MathJax (the docs extra's django-static-mathjax), not the CDN's: formulas render on a
    # machine without internet
    import runpy

    conf = runpy.run_path(str(ROOT / "docs" / "conf.py"))
    assert conf["mathjax_path"] == "mathjax/tex-mml-chtml.js"
    assert (conf["_MATHJAX"] / "tex-mml-chtml.js").is_file()
    assert len(list((conf["_MATHJAX"] / "output" / "chtml" / "fonts" / "woff-v2").glob("*.woff"))) > 10
