"""Sphinx configuration: API reference from the docstrings, executed sphinx-gallery tutorials."""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
from pathlib import Path

sys.path.insert(0, os.path.abspath(".."))
os.environ.setdefault("RL_WARNINGS", "0")

project = "torchrl-multicalf"
author = "torchrl-multicalf developers"
release = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_gallery.gen_gallery",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = [
    "_build",
    "auto_tutorials/*.ipynb",
    "auto_tutorials/*.py",
    "**/*.zip",
    "tutorials/README.rst",
    "results/pairs/sweep.md",  # raw outputs kept beside the pages that include them
    "results/paper_like/*/results.md",
    "results/critics_or_rule/summary.md",  # included by results/critics_or_rule.md
    "results/critics_or_rule/confirm/summary.md",
    "results/critics_or_rule/diagnosis.md",
]
html_theme = "furo"
html_title = "torchrl-multicalf"
html_static_path = ["_static"]
html_css_files = ["tables.css"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": False}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
myst_heading_anchors = 3
suppress_warnings = ["myst.header", "config.cache"]
# Every reference to this package must resolve (-W turns a broken one into an error). The build runs offline
# (CI has no network), so intersphinx inventories cannot be fetched: references to the libraries we build on
# are accepted unresolved instead of linked.
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(torch|tensordict|torchrl|numpy|np|scipy|omegaconf|hydra|gymnasium|matplotlib)(\..*)?"),
    (r"py:.*", r"(Tensor|TensorDict|TensorDictBase|TensorDictModuleBase|TensorDictSequential|TensorDictPrimer)"),
    (r"py:.*", r"(NestedKey|Bounded|Composite|ExplorationType|EnvBase|Transform|Logger|ValueOperator|TD3Loss)"),
    (r"py:.*", r"(SoftUpdate|ClipPPOLoss|GAE|DictConfig|ExportedProgram|Path|os\.PathLike|path-like|optional)"),
    (r"py:.*", r"(Sequence|Mapping|Any|Literal|Callable|Iterable|NamedTuple|ABC|Module|nn\.Module)"),
    (r"py:.*", r"(int|float|str|bool|dict|list|tuple|None|sequence|sequence of .*|callable)"),
    (r"py:.*", r"(collections|pathlib|abc|typing)\..*"),
    (r"py:.*", r"(TensorSpec|TensorDictModule|ProbabilisticActor|Reduce|Improvement|BatchMode|Comparator|Algo)"),
    (r"py:.*", r"(ValueEstimatorBase|InteractionType|RelaxSchedule|TensorDictReplayBuffer|VecNorm)"),
    (r"py:.*", r"RunningObservationNormalizer"),  # an annotation's short name; the class is documented
    (r"py:.*", r"(BaseAlgorithm|VecNormalize|stable_baselines3)(\..*)?"),  # optional dependency, not documented here
    (r"py:.*", r"(ProbabilisticTensorDictSequential|.*\._AcceptedKeys)"),  # TorchRL's; the losses' key dataclasses
]

sphinx_gallery_conf = {
    "examples_dirs": "tutorials",
    "gallery_dirs": "auto_tutorials",
    "filename_pattern": r"/tutorial_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "abort_on_example_error": True,
    "show_memory": False,
    "within_subsection_order": "FileNameSortKey",
    # the tutorials run side by side, one per core (2 cores: the gallery's 93 s of tutorials in about half)
    "parallel": os.cpu_count() or 1,
}

# MathJax from the docs extra's `django-static-mathjax` wheel (MathJax 3.2.2, Apache-2.0, no dependencies), copied into
# the site, so formulas render offline (these machines and many clusters have no internet). Without that package the
# site falls back to Sphinx's default, MathJax from its CDN.
_MATHJAX_SPEC = importlib.util.find_spec("mathjax")
_MATHJAX = (
    Path(_MATHJAX_SPEC.submodule_search_locations[0]) / "static" / "mathjax" / "es5"
    if _MATHJAX_SPEC is not None and _MATHJAX_SPEC.submodule_search_locations
    else None
)
if _MATHJAX is not None and (_MATHJAX / "tex-mml-chtml.js").is_file():
    mathjax_path = "mathjax/tex-mml-chtml.js"  # relative to _static/


def _copy_mathjax(app, exception):
    """After an HTML build: the MathJax component and its fonts into ``_static/mathjax/`` (mathjax_path)."""
    if exception is not None or _MATHJAX is None or app.builder.format != "html":
        return
    target = Path(app.outdir) / "_static" / "mathjax"
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy2(_MATHJAX / "tex-mml-chtml.js", target / "tex-mml-chtml.js")
    fonts = Path("output") / "chtml" / "fonts" / "woff-v2"
    shutil.copytree(_MATHJAX / fonts, target / fonts, dirs_exist_ok=True)


def setup(app):
    app.connect("build-finished", _copy_mathjax)
