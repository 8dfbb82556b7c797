"""mkdocs hook: the pages and files the site takes from outside `docs/`.

- Tutorials. `docs/notebooks` is a relative symlink to `../notebooks`, so every
  notebook there is a page (rendered by mkdocs-jupyter). The `Tutorials` entry of the
  nav is filled in from the notebooks that exist, in `TUTORIAL_ORDER` first and any
  others after them alphabetically, so a notebook that is missing (or new) never
  breaks the build. The marker `<!-- tutorials -->` in a page becomes a list of them,
  each with its title and the first sentence of its introduction.
- Executed notebooks. When `CTR_JAX_EXECUTED_NOTEBOOKS` names a folder, a notebook
  found there under the same file name is rendered instead of the one in
  `notebooks/` (the site shows its outputs; it is still not executed here).
- Figures. Every PNG in `benchmarks/results/` is published as `figures/NAME.png`,
  so pages show the committed benchmark figures without a copy under `docs/`.
- MathJax. nbconvert puts a MathJax 2 loader into every notebook's HTML; it is taken
  out, so that one MathJax (`docs/javascripts/mathjax.js`) typesets every page.
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

from mkdocs.structure.files import File

log = logging.getLogger("mkdocs.hooks.site_files")

ROOT = Path(__file__).resolve().parent.parent.parent
NOTEBOOKS = "notebooks"  # folder under docs/, a symlink to ../notebooks
NAV_TITLE = "Tutorials"
TUTORIAL_ORDER = [
    "quickstart",
    "concentric_tubes",
    "tendon_robots",
    "jacobians",
    "workspace",
    "calibration",
    "howto",
    "control",
    "force_sensing",
    "dynamics",
]
EXECUTED_ENV = "CTR_JAX_EXECUTED_NOTEBOOKS"
FIGURES_SRC = ROOT / "benchmarks" / "results"
FIGURES_DEST = "figures"

TUTORIALS_MARKER = re.compile(r"<!--\s*tutorials\s*-->")
_NBCONVERT_MATHJAX = re.compile(
    r"<!-- Load mathjax -->.*?<!-- End of mathjax configuration -->", re.DOTALL
)

_tutorials: list[str] = []


def _notebooks(docs_dir: Path) -> list[str]:
    folder = docs_dir / NOTEBOOKS
    if not folder.is_dir():
        return []
    found = sorted(p.stem for p in folder.glob("*.ipynb"))
    ordered = [n for n in TUTORIAL_ORDER if n in found]
    return ordered + [n for n in found if n not in TUTORIAL_ORDER]


def on_config(config):
    names = _notebooks(Path(config.docs_dir))
    _tutorials[:] = names
    missing = [n for n in TUTORIAL_ORDER if n not in names]
    if missing:
        log.info("tutorials not written yet (left out of the nav): %s", ", ".join(missing))
    entries = [f"{NOTEBOOKS}/{n}.ipynb" for n in names]
    for item in config.nav or []:
        if isinstance(item, dict) and NAV_TITLE in item:
            index = item[NAV_TITLE]
            index = [index] if isinstance(index, str) else list(index)
            item[NAV_TITLE] = index + [e for e in entries if e not in index]
            break
    return config


def _summary(path: Path) -> tuple[str, str]:
    """The title (first `# ` heading) and the first sentence after it."""
    try:
        cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
    except (OSError, ValueError, KeyError):
        return path.stem, ""
    for cell in cells:
        if cell.get("cell_type") != "markdown":
            continue
        text = cell["source"] if isinstance(cell["source"], str) else "".join(cell["source"])
        title, rest = path.stem, text
        match = re.match(r"\s*#\s+(.+)\n?", text)
        if match:
            title, rest = match.group(1).strip(), text[match.end():]
        paragraph = rest.strip().split("\n\n")[0].replace("\n", " ")
        sentence = re.split(r"(?<=[.!?])\s+(?=[A-Z`])", paragraph, maxsplit=1)[0]
        return title, sentence
    return path.stem, ""


def on_page_markdown(markdown, page, config, files):
    if not TUTORIALS_MARKER.search(markdown):
        return markdown
    folder = Path(config.docs_dir) / NOTEBOOKS
    here = Path(page.file.src_uri).parent
    lines = []
    for name in _tutorials:
        title, sentence = _summary(folder / f"{name}.ipynb")
        link = os.path.relpath(f"{NOTEBOOKS}/{name}.ipynb", here).replace(os.sep, "/")
        lines.append(f"- [{title}]({link})" + (f": {sentence}" if sentence else ""))
    if not lines:
        lines = ["No tutorial notebooks yet."]
    return TUTORIALS_MARKER.sub(lambda m: "\n".join(lines), markdown)


def on_files(files, config):
    executed = os.environ.get(EXECUTED_ENV)
    if executed:
        folder = Path(executed)
        for f in files:
            if f.src_uri.startswith(f"{NOTEBOOKS}/") and f.src_uri.endswith(".ipynb"):
                copy = folder / Path(f.src_uri).name
                if copy.is_file():
                    # mkdocs-jupyter wraps the File; both cache their own abs_src_path.
                    for target in [f] + ([f.file] if hasattr(f, "file") else []):
                        target.abs_src_path = str(copy.resolve())
                    log.info("rendering the executed copy %s", copy)
    if FIGURES_SRC.is_dir():
        for png in sorted(FIGURES_SRC.glob("*.png")):
            uri = f"{FIGURES_DEST}/{png.name}"
            if files.get_file_from_path(uri) is None:
                files.append(File.generated(config, uri, abs_src_path=str(png)))
    return files


def on_post_page(output, page, config):
    if page.file.src_uri.endswith(".ipynb"):
        output = _NBCONVERT_MATHJAX.sub("", output)
    return output
