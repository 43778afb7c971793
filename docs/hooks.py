"""MkDocs hooks: what the site shows that the code, not a page, holds.

- The committed leaderboards (``leaderboards/**``: pages, images, HTML reports) join the site
  as they are, so the site cannot hold a copy of a page that drifts from the file
  ``bench leaderboard`` wrote.
- ``<!-- generated:cli -->`` becomes every ``bench`` command's ``--help``, from the parser.
- ``<!-- generated:model MODULE.CLASS -->`` becomes the fields of that pydantic model (a run's
  config file, ``OCPSettings``).
- A link from a docs page to ``../leaderboards/...`` (right in the Markdown source, where the
  leaderboards sit beside docs/) is pointed at the copy the site holds.
- Sphinx roles in docstrings (``:class:`X```) lose the role on the API pages.
- ``<!-- generated:settings -->`` becomes the settings of every built-in plugin, from their
  pydantic models (defaults, types and descriptions as ``bench describe-*`` prints them).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import typing
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files
from pydantic_core import PydanticUndefined

REPO = Path(__file__).resolve().parent.parent
LEADERBOARDS = "leaderboards"
KINDS = ("problem", "generator", "refiner")
HELP_WIDTH = "100"  # argparse wraps --help to $COLUMNS
GENERATED_MODEL = re.compile(r"<!-- generated:model ([\w.]+) -->")
SPHINX_ROLE = re.compile(r":(?:class|meth|func|mod|attr|data|exc|obj):(?=<code>)")


def on_files(files: Files, config: Any) -> Files:
    for path in sorted((REPO / LEADERBOARDS).rglob("*")):
        if path.is_file() and path.suffix in {".md", ".png", ".svg", ".html"}:
            files.append(File(path.relative_to(REPO).as_posix(), str(REPO), config.site_dir,
                              config.use_directory_urls))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    if "<!-- generated:cli -->" in markdown:
        markdown = markdown.replace("<!-- generated:cli -->", cli_reference())
    markdown = GENERATED_MODEL.sub(lambda m: "\n".join(_settings_table(_import(m[1]))),
                                   markdown)
    markdown = _leaderboard_links(markdown, page.file.src_uri)
    if "<!-- generated:settings -->" in markdown:
        markdown = markdown.replace("<!-- generated:settings -->", settings_reference())
    return markdown


def on_page_content(html: str, page: Any, config: Any, files: Files) -> str:
    return SPHINX_ROLE.sub("", html)


def _import(dotted: str) -> Any:
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


def _leaderboard_links(markdown: str, src_uri: str) -> str:
    """``](../leaderboards/x.md)`` from docs/a/b.md names the repository's file; in the site
    that file is ``leaderboards/x.md`` beside the pages, one level up fewer."""
    depth = src_uri.count("/")
    return markdown.replace("](" + "../" * (depth + 1) + LEADERBOARDS + "/",
                            "](" + "../" * depth + LEADERBOARDS + "/")


def cli_reference() -> str:
    """Each command's ``--help``, as ``bench COMMAND --help`` prints it."""
    from bench.cli.main import build_parser

    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_WIDTH
    try:
        parser = build_parser()
        commands = next(a for a in parser._actions
                        if isinstance(a, argparse._SubParsersAction))
        parts = ["## bench", "", "```text", parser.format_help().rstrip(), "```", ""]
        for name, sub in commands.choices.items():
            parts += [f"## bench {name}", "", "```text", sub.format_help().rstrip(), "```", ""]
    finally:
        if previous is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = previous
    return "\n".join(parts)


def settings_reference() -> str:
    """A table per built-in plugin: each setting, its type, default and meaning."""
    from bench.registry import create, names, plugin_class

    parts: list[str] = []
    for kind in KINDS:
        parts += [f"## {kind.capitalize()}s", ""]
        for name in names(kind):
            cls = plugin_class(kind, name)
            if cls.__module__.split(".")[0] not in {"problems", "generators", "refiners"}:
                continue  # a third-party plugin installed beside: not ours to document
            plugin = create(kind, name)
            parts += [f"### {name}", "", _cell(cls.description), "",
                      f"`--{_flag(kind)} {name}.KEY=VALUE` sets one of these; "
                      f"`bench describe{'' if kind == 'problem' else '-' + kind} {name}` "
                      "prints them.", ""]
            parts += _settings_table(type(plugin.settings))
            model = getattr(cls, "TrainSettings", None)
            if model is not None:
                parts += ["", f"Training settings (`bench train --generator {name} "
                          "--train-set KEY=VALUE`):", ""]
                parts += _settings_table(model)
            parts.append("")
    return "\n".join(parts)


def _flag(kind: str) -> str:
    return {"problem": "set", "generator": "generator-set", "refiner": "refiner-set"}[kind]


def _settings_table(model: Any) -> list[str]:
    rows = ["| setting | type | default | meaning |", "| --- | --- | --- | --- |"]
    for key, kind, default, meaning in _fields(model):
        shown = ("required" if default is PydanticUndefined else
                 "`" + " ".join(repr(default).split()).replace("|", "\\|") + "`")
        rows.append(f"| `{key}` | {_cell(kind)} | {shown} | {_cell(meaning)} |")
    return rows


def _fields(model: Any, prefix: str = "") -> list[tuple[str, str, Any, str]]:
    """(dotted name, type, default, description) of each field; nested models flattened."""
    from pydantic import BaseModel

    out = []
    for key, info in model.model_fields.items():
        annotation = info.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            out += _fields(annotation, f"{prefix}{key}.")
            continue
        default = info.get_default(call_default_factory=True)
        out.append((prefix + key, _type_name(annotation), default, info.description or ""))
    return out


def _type_name(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(annotation))
    if isinstance(annotation, type) and origin is None:
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _cell(text: str) -> str:
    # brackets escaped: "[m]" after "[0, 2]" would read as a markdown reference link
    text = " ".join(str(text).split())
    return text.replace("|", "\\|").replace("[", "\\[").replace("]", "\\]")
