"""Screenshot of the labelling page (README): a simulated scan served by `LabelServer`, Chromium headless.

    .venv/bin/python examples/label_screenshot.py --out examples/figures/label_page.png

Needs Debian's chromium and chromium-driver and the selenium package (in the test extra).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from spinefuse.label import LabelServer, open_workspace
from spinefuse.label.document import Extent, labels_document, save_labels
from spinefuse.sim.anatomy import sample_subject
from spinefuse.sim.session import SimulationConfig, simulate_session


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("examples/figures/label_page.png"))
    args = parser.parse_args()
    from selenium import webdriver

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scan.mcap"
        subject = sample_subject(np.random.default_rng(3), "S-shot")
        simulate_session(
            subject, path, config=SimulationConfig(frame_size=(256, 192)), seed=3, session_id="scan"
        )
        workspace = open_workspace(path)
        truth = workspace.session.labels
        extents = [Extent(s.level, s.start_mm, s.end_mm) for s in truth.levels if s.level != "S1"][:4]
        save_labels(workspace.labels_file, labels_document(extents, workspace.sha256, annotator="example"))
        server = LabelServer(workspace, port=0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        options = webdriver.ChromeOptions()
        options.binary_location = shutil.which("chromium") or "chromium"
        for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,760"):
            options.add_argument(flag)
        page = webdriver.Chrome(
            options=options, service=webdriver.ChromeService(shutil.which("chromedriver"))
        )
        try:
            page.get(server.url)
            time.sleep(2.0)
            page.execute_script(
                "spinefuse.state.selected = 1; document.getElementById('scrub').value = 140;"
                "document.getElementById('scrub').dispatchEvent(new Event('input'));"
            )
            time.sleep(1.0)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.save_screenshot(str(args.out))
        finally:
            page.quit()
            server.shutdown()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
