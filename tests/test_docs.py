"""The documentation site: built by MkDocs in strict mode, once per session.

* Every command's page lists exactly the options its ``needle-ompl COMMAND --help`` prints
  (the CLI's entry point, tests/clirun.py; each sub-command of ``scene`` and ``experiment``
  against its own ``--help``).
* Every module found by importing the packages (``needle_ompl`` and the plugin packages the
  entry points name) has an API page carrying its docstring.
* A broken internal link fails the strict build, naming the link (a copy of the site's
  sources with one link broken).
* The README is a landing page: at most 250 lines, the two commands at the top, its links
  resolve.
* In headless Chromium (``browser``): the home page and the ``plan`` page render their text,
  every image loads, and no console error or failed request occurs.
"""

from __future__ import annotations

import functools
import html
import importlib
import os
import re
import shutil
import subprocess
import sys
import threading
from html.parser import HTMLParser
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from importlib.metadata import entry_points
from pathlib import Path
from pkgutil import walk_packages

import clirun
import pytest

from needle_ompl.commands import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
TWO_COMMANDS = ("bash scripts/run.sh", "bash scripts/test.sh")
PLUGIN_GROUPS = ("needle_ompl.planners", "needle_ompl.costs", "needle_ompl.scenes")


def mkdocs_build(config_dir: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
                          cwd=config_dir, capture_output=True, text=True, timeout=600,
                          env=os.environ | {"NO_MKDOCS_2_WARNING": "1"})


@pytest.fixture(scope="session")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    done = mkdocs_build(ROOT, out)
    assert done.returncode == 0, done.stderr
    return out


class _Sections(HTMLParser):
    """Per heading id (``h2``), the texts of the ``<dt>`` entries below it."""

    def __init__(self) -> None:
        super().__init__()
        self.sections: dict[str, list[str]] = {}
        self.current: str | None = None
        self.in_dt = False

    def handle_starttag(self, tag, attrs):
        if tag == "h2":
            self.current = dict(attrs).get("id")
            self.sections.setdefault(self.current, [])
        elif tag == "dt":
            self.in_dt = True
            self.sections[self.current].append("")

    def handle_endtag(self, tag):
        if tag == "dt":
            self.in_dt = False

    def handle_data(self, data):
        if self.in_dt:
            self.sections[self.current][-1] += data


def page_options(page: str) -> dict[str, set[str]]:
    """Heading id -> the option strings (``-h``, ``--time``) its entries name."""
    parser = _Sections()
    parser.feed(page)
    words = {sid: [part.split(" ")[0] for entry in dts for part in entry.split(", ")]
             for sid, dts in parser.sections.items()}
    return {sid: {w for w in ws if w.startswith("-")} for sid, ws in words.items()}


def cli_help(*words: str) -> str:
    done = clirun.run(*words, "--help", env={"COLUMNS": "100"})
    assert done.returncode == 0, done.stderr
    return done.stdout


def help_options(text: str) -> set[str]:
    """The option strings of an argparse ``--help``: each line indented two spaces that begins
    with a dash lists one argument's (``-h, --help``, ``--cost {force,length,risk}``)."""
    out = set()
    for line in text.splitlines():
        if re.match(r"^  -", line):
            invocation = re.split(r"\s{2,}", line.strip())[0]
            out.update(re.findall(r"(?:^|, )(-{1,2}[A-Za-z0-9][\w-]*)", invocation))
    return out


def help_subcommands(text: str) -> list[str]:
    """The sub-commands a ``--help`` lists under its positional argument (indented four)."""
    return re.findall(r"^    (\w[\w-]*)", text.split("positional arguments:")[1].split("options:")[0], re.M)


def test_help_parsing_reads_argparse_output():
    text = ("usage: x\n\noptions:\n  -h, --help            show this help message and exit\n"
            "  --cost {force,length}\n                        objective --not-an-option here\n"
            "  --time SECONDS        time budget\n")
    assert help_options(text) == {"-h", "--help", "--cost", "--time"}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_command_page_lists_exactly_the_options_of_help(site, command):
    sections = page_options((site / "commands" / f"{command}.html").read_text())
    text = cli_help(command)
    assert sections["options"] == help_options(text)
    subs = help_subcommands(text) if "positional arguments:" in text else []
    page_subs = sorted(sid.removeprefix("options-") for sid in sections if sid.startswith("options-"))
    assert page_subs == sorted(subs)
    for sub in subs:
        assert sections[f"options-{sub}"] == help_options(cli_help(command, sub)), sub


def test_plan_page_shows_help_text_default_and_choices(site):
    page = (site / "commands" / "plan.html").read_text()
    assert "time budget" in page and "Default: <code>10.0</code>" in page
    assert "Choices: <code>tree</code>, <code>local</code>" in page  # --correction (--cost takes a name)


def imported_modules() -> set[str]:
    """Every public module of ``needle_ompl`` and of the packages the plugin entry points live
    in, as the import system finds them."""
    packages = {"needle_ompl"} | {ep.value.split(":")[0].rpartition(".")[0]
                                  for group in PLUGIN_GROUPS for ep in entry_points(group=group)}
    found = set(packages)
    for name in packages:
        package = importlib.import_module(name)
        found.update(m.name for m in walk_packages(package.__path__, f"{name}.")
                     if not m.name.rpartition(".")[2].startswith("_"))
    return found


def test_every_module_has_an_api_page_with_its_docstring(site):
    modules = imported_modules()
    assert {"needle_ompl.force", "needle_ompl.cli", "needle_ompl.planners.rgrrt"} <= modules
    pages = {p.stem for p in (site / "api").glob("*.html")}
    assert modules <= pages, sorted(modules - pages)
    for name in modules:
        doc = importlib.import_module(name).__doc__
        if doc:
            first = re.sub(r"[`*]|:\w+:", "", doc.strip().splitlines()[0]).split()[:4]
            text = html.unescape(re.sub(r"<[^>]+>", "", (site / "api" / f"{name}.html").read_text()))
            assert " ".join(first) in " ".join(text.split()), name


def test_strict_build_fails_on_a_broken_link(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("mkdocs.yml", "pyproject.toml"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "docs", src / "docs")
    (src / "scripts").mkdir()
    for name in ("docs_hooks.py", "docs_griffe.py"):
        shutil.copy(ROOT / "scripts" / name, src / "scripts" / name)
    for folder in ("needle_ompl", "planners", "costs", "scenes"):
        (src / folder).symlink_to(ROOT / folder)
    tour = src / "docs" / "tour.md"
    assert "(planning.md)" in tour.read_text()
    tour.write_text(tour.read_text().replace("(planning.md)", "(planing.md)", 1))
    done = mkdocs_build(src, tmp_path / "site")
    assert done.returncode != 0
    warnings = [line for line in done.stderr.splitlines() if line.startswith("WARNING")]
    assert warnings and all("planing.md" in w and "tour.md" in w for w in warnings), done.stderr


def test_readme_is_a_landing_page_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    lines = text.splitlines()
    assert len(lines) <= 250
    head = "\n".join(lines[:40])
    assert all(c in head for c in TWO_COMMANDS)
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    assert "docs/performance.md" in links
    missing = [link for link in links if "://" not in link and not (ROOT / link).exists()]
    assert not missing


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def served_site(site):
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(site)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


def open_page(browser_obj, url: str):
    page = browser_obj.new_page()
    problems: list[str] = []
    page.on("console", lambda msg: problems.append(msg.text) if msg.type == "error" else None)
    page.on("pageerror", lambda exc: problems.append(str(exc)))
    page.on("requestfailed", lambda req: problems.append(f"failed: {req.url}"))
    page.goto(url, wait_until="load")
    page.wait_for_function("[...document.images].every(i => i.complete)")
    return page, problems


@pytest.mark.browser
def test_site_renders_in_chromium(served_site):
    from playwright.sync_api import sync_playwright

    from needle_ompl.viz import browser

    if browser.chromium_path() is None:
        pytest.skip("no chromium installed (apt-get install chromium)")
    with sync_playwright() as pw:
        chromium = browser.launch(pw)
        try:
            page, problems = open_page(chromium, f"{served_site}/index.html")
            assert page.title().startswith("needle-ompl")
            body = page.inner_text("article")
            assert all(c in body for c in TWO_COMMANDS)
            widths = page.eval_on_selector_all("article img", "imgs => imgs.map(i => i.naturalWidth)")
            assert widths and all(w > 0 for w in widths)
            page, more = open_page(chromium, f"{served_site}/commands/plan.html")
            problems += more
            assert page.inner_text("article h1").startswith("needle-ompl plan")
            assert page.locator("article dt code", has_text=re.compile(r"^--time SECONDS$")).count() == 1
            assert page.get_by_text("time budget", exact=True).is_visible()
            page, more = open_page(chromium, f"{served_site}/tour.html")
            problems += more
            widths = page.eval_on_selector_all("article img", "imgs => imgs.map(i => i.naturalWidth)")
            assert len(widths) >= 5 and all(w > 0 for w in widths)
        finally:
            chromium.close()
    assert not problems, problems
