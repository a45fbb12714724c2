"""The chest-CT screenshots of the README: ``view_chest_ct.png`` and ``view_chest_ct_skin.png``.

    .venv/bin/python scripts/shots_chest_ct.py [--out docs] [--time 5] [--skin-time 2]

1. ``needle-ompl scene chest-ct`` (slicerio's CTChest4 segmentation and the lung-biopsy scene)
   into a temporary folder; the force and the length plan of ``lung_biopsy.yaml``
   (``plan --time T``); ``view FORCE LENGTH --image CT --html``; a headless Chromium
   (:mod:`needle_ompl.viz.browser`) photographs the page as it first shows:
   ``OUT/view_chest_ct.png``.
2. The same segmentation as a skin-entry scene (``scene from-segmentation ... --entry skin``,
   the lung biopsy's target and tissue), three alternatives (``plan --alternatives 3``),
   viewed the same way without the CT (the skin, the ribs near the corridor and the plans):
   ``OUT/view_chest_ct_skin.png``.

Prints each page's size. Needs Debian's ``chromium`` and the ``playwright`` package.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from needle_ompl.viz import browser

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "needle_ompl.cli"]
SKIN_SCENE = ["--obstacle-labels",
              "cervical vertebral column,thoracic vertebral column,lumbar vertebral column,vessels",
              "--target", "78.076,-48.8178,-136.9167", "--target-direction", "0.017293,-0.998654,-0.048898",
              "--entry", "skin",
              "--tissue-labels", "tissue:0.24:47.7,right lung+left lung:0.155:20"]
"""The skin-entry lung biopsy: the lung-biopsy scene's target and tissue, entry anywhere."""


def run(*args: str) -> str:
    done = subprocess.run([*CLI, *args], check=True, capture_output=True, text=True)
    return done.stdout.strip().splitlines()[-1]


def ct_image() -> Path:
    import slicerio

    return Path(slicerio.__file__).parent / "data" / "CTChest4.nrrd"


def photograph(chromium, html: Path, png: Path) -> None:
    context = chromium.new_context(viewport=browser.VIEWPORT)
    try:
        page = context.new_page()
        page.goto(html.resolve().as_uri())
        browser.wait_for_scene(page)
        browser.screenshot(page, png)
    finally:
        context.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs", help="folder of the pictures (default docs)")
    ap.add_argument("--time", type=float, default=5.0, help="planning budget of the two plans, s (default 5)")
    ap.add_argument("--skin-time", type=float, default=2.0,
                    help="planning budget of each skin alternative, s (default 2)")
    args = ap.parse_args()
    if browser.chromium_path() is None:
        sys.exit("no chromium found (apt-get install chromium, or set NEEDLE_OMPL_CHROMIUM)")
    from playwright.sync_api import sync_playwright

    ct = str(ct_image())
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        run("scene", "chest-ct", "--out", str(d))
        plans = []
        for cost in ("force", "length"):
            plans.append(str(d / f"{cost}.json"))
            print(run("plan", str(d / "lung_biopsy.yaml"), "--cost", cost, "--time", str(args.time),
                      "--out", plans[-1]))
        print(run("view", *plans, "--image", ct, "--html", str(d / "fixed.html")))
        skin = str(d / "skin.yaml")
        run("scene", "from-segmentation", str(d / "chest_ct.seg.nrrd"), *SKIN_SCENE, "--out", skin)
        subprocess.run([*CLI, "plan", skin, "--time", str(args.skin_time), "--alternatives", "3",
                        "--out", str(d / "p.json")], check=True)
        alts = [str(d / name) for name in ("p.json", "p.2.json", "p.3.json") if (d / name).exists()]
        print(run("view", *alts, "--html", str(d / "skin.html")))
        args.out.mkdir(parents=True, exist_ok=True)
        with sync_playwright() as pw:
            chromium = browser.launch(pw)
            try:
                shots = (("fixed.html", "view_chest_ct.png"), ("skin.html", "view_chest_ct_skin.png"))
                for html, name in shots:
                    photograph(chromium, d / html, args.out / name)
                    print(f"wrote {args.out / name}")
            finally:
                chromium.close()


if __name__ == "__main__":
    main()
