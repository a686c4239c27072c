"""Make the screenshots of docs/foxglove.md with the shared Lichtblick viewer (../shared/lichtblick).

    .venv/bin/python scripts/viewer_screenshots.py RUN.mcap RECOVERED.mcap OUT_DIR

RUN.mcap: a default `rescue-ctl run --sitl` recording; RECOVERED.mcap: a killed default run after
`rescue-ctl recover`. Writes docs/images/*.png (at most 1280 px wide, each under 300 KB) from:
the whole layout played to the end (`view.py --play`), the 3D panel zoomed out (the layout's
camera) and zoomed in on the offload links at a moment when the most UAVs transmit (a copy of the layout whose camera
frames it, seeked to that moment), the plots, and the recovered run.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
VIEW = ROOT.parent / "shared" / "lichtblick" / "view.py"
IMAGES = ROOT / "docs" / "images"
LAYOUT = ROOT / "docs" / "foxglove-layout.json"


def view(record: Path, layout: Path, out: Path, *extra: str) -> Path:
    subprocess.run([sys.executable, str(VIEW), str(record), str(layout), str(out), *extra], check=True)
    return out


def transmitting(record: Path) -> tuple[int, tuple[float, float]]:
    """A moment when the most UAVs transmit, for the longest time (the middle of the gap before the
    next /scene/fleet update), and the centre of their offload lines."""
    updates = []
    with open(record, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, message, scene in reader.iter_decoded_messages(topics=["/scene/fleet"]):
            mids = [
                (
                    (e.lines[0].points[0].x + e.lines[0].points[1].x) / 2,
                    (e.lines[0].points[0].y + e.lines[0].points[1].y) / 2,
                )
                for e in scene.entities
                if e.id.startswith("uav/") and e.lines
            ]
            updates.append((message.log_time, mids))
    spans = [(len(mids), nxt - t, (t + nxt) // 2, mids) for (t, mids), (nxt, _) in zip(updates, updates[1:]) if mids]
    if not spans:
        raise SystemExit(f"{record}: no offload line on /scene/fleet")
    _, _, t, mids = max(spans)
    return t, (sum(x for x, _ in mids) / len(mids), sum(y for _, y in mids) / len(mids))


def save(src: Path, name: str, crop: tuple[int, int, int, int] | None = None, width: int = 1280) -> None:
    im = Image.open(src).convert("RGB")
    if crop:
        im = im.crop(crop)
    if im.width > width:
        im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
    dst = IMAGES / name
    im.save(dst, optimize=True)
    colors = 256
    while dst.stat().st_size > 300_000 and colors >= 32:  # a palette keeps screenshots small
        im.quantize(colors=colors, dither=Image.Dither.NONE).save(dst, optimize=True)
        colors //= 2
    print(dst, dst.stat().st_size, file=sys.stderr)


def main(run: Path, recovered: Path, out: Path) -> None:
    IMAGES.mkdir(parents=True, exist_ok=True)
    played = view(run, LAYOUT, out / "played", "--play", "--no-settings")
    save(played / "page.png", "foxglove-layout.png")
    save(played / "panel-3D_scene.png", "foxglove-3d-zone.png")
    for pid in ("latency", "energy", "queues", "completion"):
        save(played / f"panel-Plot_{pid}.png", f"foxglove-plot-{pid}.png", width=900)
    save(played / "panel-Tab_mavlink-tab0-Decisions.png", "foxglove-decisions.png", width=900)

    t, (x, y) = transmitting(run)
    layout = json.loads(LAYOUT.read_text())
    cam = layout["configById"]["3D!scene"]["cameraState"]
    cam.update(distance=30000, targetOffset=[x, y, 0], phi=45)
    zoomed = out / "zoomed-layout.json"
    zoomed.write_text(json.dumps(layout))
    near = view(
        run,
        zoomed,
        out / "zoomed",
        "--seek",
        f"{t // 10**9}.{t % 10**9:09d}",
        "--no-settings",
        "--no-sidebars",
        "--no-panels",
    )
    save(near / "page.png", "foxglove-3d-near.png", crop=(320, 60, 1215, 735))  # the 3D panel of page.png

    rec = view(recovered, LAYOUT, out / "recovered", "--no-panels", "--no-settings")
    save(rec / "page.png", "foxglove-recovered.png")


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    main(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]))
