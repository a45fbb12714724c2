"""MkDocs hooks (``hooks:`` in mkdocs.yml): the pages generated at build time.

* ``commands/<name>.md``: one page per command of ``needle-ompl``, rendered from the very
  parser that ``needle-ompl <name> --help`` prints (:func:`needle_ompl.cli.build_parser`), so
  the page and ``--help`` list the same options: usage, description, every argument with its
  help, default and choices; a command with sub-commands (``scene``, ``experiment``) gets a
  section per sub-command.
* ``api/<module>.md``: one mkdocstrings page (``::: module``) per public module of every
  package that pyproject.toml installs, found by walking those packages' folders, so a module
  that moves needs no edit here.

Both are added to the navigation under the sections named ``Commands`` and ``Python API``
(after the pages listed there in mkdocs.yml). Nothing generated is written into ``docs/``.
"""

from __future__ import annotations

import argparse
import html
import re
import shutil
import tomllib
from pathlib import Path

from mkdocs.structure.files import File

from needle_ompl.cli import build_parser
from needle_ompl.commands import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
COMMANDS_NAV = "Commands"
API_NAV = "Python API"
SOURCE_TREE = "build/docs-src"
"""Where :func:`source_tree` lays out the packages (``paths:`` of the python handler)."""
_MARKDOWN_SPECIAL = re.compile(r"([\\*_\[\]{}#|])")


def text(value: str) -> str:
    """Plain text as Markdown: HTML-escaped, Markdown's emphasis and link characters escaped;
    backticks are kept, so ```needle-ompl refine``` in a help text stays code."""
    return _MARKDOWN_SPECIAL.sub(r"\\\1", html.escape(value, quote=False))


def invocation(action: argparse.Action, formatter: argparse.HelpFormatter) -> str:
    """The argument as ``--help`` shows it (``-h, --help``, ``--time SECONDS``), as code."""
    if not action.option_strings:
        return f"`{formatter._format_args(action, formatter._get_default_metavar_for_positional(action))}`"
    if action.nargs == 0:
        return ", ".join(f"`{s}`" for s in action.option_strings)
    args = formatter._format_args(action, formatter._get_default_metavar_for_optional(action))
    return ", ".join(f"`{s} {args}`" for s in action.option_strings)


def _details(action: argparse.Action) -> list[str]:
    out = []
    if action.required and action.option_strings:
        out.append("Required.")
    if action.choices is not None and not isinstance(action, argparse._SubParsersAction):
        out.append("Choices: " + ", ".join(f"`{c}`" for c in action.choices) + ".")
    if (action.nargs != 0 and action.option_strings and action.default is not None
            and action.default is not argparse.SUPPRESS):
        out.append(f"Default: `{action.default}`.")
    return out


def parser_section(parser: argparse.ArgumentParser, heading: str, anchor: str,
                   summary: str | None = None) -> list[str]:
    """One parser as Markdown: heading, description (else ``summary``, a sub-command's help
    line), usage and its arguments as a definition list (one ``<dt>`` per argument, its
    invocation; help, choices and default below)."""
    formatter = parser._get_formatter()  # argparse offers no public view of its actions
    lines = [f"## {heading} {{#{anchor}}}", ""]
    if parser.description or summary:
        lines += [text(parser.description or summary), ""]
    usage = parser.format_usage().strip()
    lines += ["```text", usage, "```", ""]
    positionals = [a for a in parser._actions if not a.option_strings and a.help is not argparse.SUPPRESS]
    options = [a for a in parser._actions if a.option_strings and a.help is not argparse.SUPPRESS]
    for title, actions in (("Arguments", positionals), ("Options", options)):
        if not actions:
            continue
        lines += [f"**{title}**", ""]
        for action in actions:
            help_text = formatter._expand_help(action) if action.help else ""
            if isinstance(action, argparse._SubParsersAction):
                choices = [f"[`{name}`](#{anchor}-{name})" for name in action.choices]
                body = text(help_text or "one of") + ": " + ", ".join(choices) + "."
            else:
                body = text(help_text) or "&nbsp;"
            lines += [invocation(action, formatter), f":   {body}", ""]
            if not isinstance(action, argparse._SubParsersAction) and _details(action):
                lines += ["    " + " ".join(_details(action)), ""]
    return lines


def command_page(name: str) -> str:
    """The Markdown page of ``needle-ompl <name>`` from the parser its ``--help`` prints."""
    top = build_parser(name)
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    parser = sub.choices[name]
    lines = [f"# needle-ompl {name}", "",
             "Generated from the command's own parser: the same text as "
             f"`needle-ompl {name} --help`.", ""]
    lines += parser_section(parser, "Usage and options", "options")
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._get_subactions()}
            for sub_name, sub_parser in action.choices.items():
                lines += parser_section(sub_parser, f"needle-ompl {name} {sub_name}", f"options-{sub_name}",
                                        helps.get(sub_name))
    return "\n".join(lines) + "\n"


def commands_index() -> str:
    """The list of commands with their one-line help."""
    lines = ["# Commands", "",
             "Every command's page is generated from its parser, as `needle-ompl COMMAND --help` "
             "prints it. Exit codes of every command: 0 success; 2 bad input (one line on stderr "
             "naming the file and field, nothing written); 3 the planner found no plan within its "
             "budget (the plan file is still written, with `solved: false`); 130 interrupted "
             "(Ctrl-C keeps what is finished).", "",
             "| command | what it does |", "|---|---|"]
    lines += [f"| [`{name}`]({name}.md) | {text(help_line)} |" for name, (_, help_line) in COMMANDS.items()]
    return "\n".join(lines) + "\n"


def installed_packages(root: Path = ROOT) -> dict[str, Path]:
    """Package name -> its folder, as pyproject.toml installs them (``packages`` and
    ``package-dir``)."""
    setup = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapped = setup.get("package-dir", {})
    out = {}
    for package in setup["packages"]:
        prefix = max((p for p in mapped if p == "" or package == p or package.startswith(p + ".")),
                     key=len, default=None)
        base = root if prefix is None else root / mapped[prefix]
        rest = package[len(prefix or ""):].lstrip(".")
        folder = base.joinpath(*rest.split(".")) if rest else base
        out[package] = folder
    return out


def api_modules(root: Path = ROOT) -> list[str]:
    """Every public module (a package's ``__init__`` included) of the installed packages, sorted;
    a folder of data files alone is none."""
    modules = []
    for package, folder in installed_packages(root).items():
        if (folder / "__init__.py").exists():
            modules.append(package)
        modules += [f"{package}.{f.stem}" for f in sorted(folder.glob("*.py"))
                    if not f.stem.startswith("_")]
    return sorted(modules)


def source_tree(dest: Path, root: Path = ROOT) -> Path:
    """The installed packages laid out under ``dest`` as Python imports them, of symbolic links
    into the repository: ``dest/needle_ompl/planners`` for the ``planners/`` folder that
    ``package-dir`` maps there. mkdocstrings reads the sources from it (``paths:`` in
    mkdocs.yml), as it finds no package that lives outside its parent's folder."""
    shutil.rmtree(dest, ignore_errors=True)
    packages = installed_packages(root)
    for package, folder in packages.items():
        target = dest.joinpath(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for entry in folder.iterdir():
            if f"{package}.{entry.name}" not in packages and entry.name != "__pycache__":
                (target / entry.name).symlink_to(entry.resolve())
    return dest


def api_page(module: str) -> str:
    return f"# `{module}`\n\n::: {module}\n"


def _fill_nav(nav: list, title: str, pages: list) -> None:
    for item in nav:
        if isinstance(item, dict) and title in item:
            item[title] = list(item[title]) + pages
            return
    raise ValueError(f"mkdocs.yml: no navigation section {title!r} to put the generated pages in")


def _generated() -> dict[str, str]:
    pages = {"commands/index.md": commands_index()}
    pages.update({f"commands/{name}.md": command_page(name) for name in COMMANDS})
    pages.update({f"api/{module}.md": api_page(module) for module in api_modules()})
    return pages


def on_startup(command, **kwargs):
    source_tree(ROOT / SOURCE_TREE)  # before mkdocstrings looks at its paths


def on_config(config, **kwargs):
    _fill_nav(config["nav"], COMMANDS_NAV,
              [{"Overview": "commands/index.md"}] + [{name: f"commands/{name}.md"} for name in COMMANDS])
    packages = installed_packages()
    groups: dict[str, list] = {}
    for module in api_modules():
        package = module if module in packages else module.rpartition(".")[0]
        groups.setdefault(package, []).append({module: f"api/{module}.md"})
    _fill_nav(config["nav"], API_NAV, [{package: pages} for package, pages in groups.items()])
    return config


def on_files(files, config, **kwargs):
    for uri, content in _generated().items():
        files.append(File.generated(config, uri, content=content))
    return files
