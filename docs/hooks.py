"""MkDocs hook: the committed results' figures and self-contained reports join the site.

The experiment pages show figures that live in `results/` (where the commands that make them write them),
outside `docs/`. Copying them into `docs/` would keep two copies; this hook adds them to the build
instead, at `results/...` in the site, so a page links `../results/study/index.html` and `--strict`
checks that the file exists.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File, Files

KINDS = ("*.png", "index.html")
"""What the site carries from `results/`: figures and the reports' self-contained HTML pages."""


def on_files(files: Files, config) -> Files:
    root = Path(config["config_file_path"]).resolve().parent
    for pattern in KINDS:
        for path in sorted((root / "results").rglob(pattern)):
            rel = path.relative_to(root).as_posix()
            files.append(File(rel, src_dir=str(root), dest_dir=config["site_dir"],
                              use_directory_urls=config["use_directory_urls"]))
    return files
