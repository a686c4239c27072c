"""The `rescue` MAVLink 2 dialect, generated from the XML in this package.

`message_definitions/rescue.xml` holds our messages (ids 52100–52199) and
includes `common.xml`. The upstream definitions it builds on (`common.xml`,
`standard.xml`, `minimal.xml`) are the ones the installed pymavlink ships, so the
generated module matches pymavlink's own `common` message for message.

On first import the dialect is generated with pymavlink's mavgen into
`mavlink_bridge/_generated/` (or, where the package is read-only, a user cache
directory); it is regenerated whenever a definition changes, ours or pymavlink's
(a digest of the definitions is kept beside the module). Generated code is never
edited by hand.

    from mavlink_bridge.dialect import rescue
    mav = rescue.MAVLink(None, srcSystem=255, srcComponent=190)
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import shutil
import tempfile
from pathlib import Path

DEFINITIONS = Path(__file__).resolve().parent / "message_definitions"
XML = DEFINITIONS / "rescue.xml"
UPSTREAM = ("common.xml", "standard.xml", "minimal.xml")


def _upstream_dir() -> Path:
    """Where the installed pymavlink keeps the MAVLink 2 definitions it was generated from."""
    import pymavlink

    return Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def _definition_files() -> list[Path]:
    return [XML] + [_upstream_dir() / name for name in UPSTREAM]


def definitions_digest() -> str:
    h = hashlib.sha256()
    for path in _definition_files():
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _candidate_dirs() -> list[Path]:
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rescue-ctl"
    return [Path(__file__).resolve().parent / "_generated", cache, Path(tempfile.gettempdir()) / "rescue-ctl"]


def generate(out: Path) -> Path:
    """Run mavgen (Python 3, MAVLink 2) on rescue.xml; returns the module's path."""
    from pymavlink.generator import mavgen

    out.mkdir(parents=True, exist_ok=True)
    target = out / "rescue.py"
    # mavgen names the dialect after its output file: write rescue.py in a private folder beside the
    # target, so that every generation is the same text and concurrent generators do not collide
    with (
        tempfile.TemporaryDirectory(prefix=".rescue-gen-", dir=out) as gen_dir,
        tempfile.TemporaryDirectory(prefix="rescue-xml-") as xml_dir,
    ):
        tmp = Path(gen_dir) / "rescue.py"
        opts = mavgen.Opts(str(tmp), wire_protocol=mavgen.mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        # mavgen resolves <include> beside the including file: lay ours and pymavlink's side by side
        for path in _definition_files():
            shutil.copyfile(path, Path(xml_dir) / path.name)
        with contextlib.redirect_stdout(io.StringIO()):
            ok = mavgen.mavgen(opts, [str(Path(xml_dir) / XML.name)])
        if not ok or not tmp.exists():
            raise RuntimeError(f"mavgen failed on {XML}")
        os.replace(tmp, target)  # atomic: a concurrent importer sees the old or the new module
    (out / "rescue.digest").write_text(definitions_digest())
    return target


def _module_path() -> Path:
    digest = definitions_digest()
    errors = []
    for d in _candidate_dirs():
        target = d / "rescue.py"
        stamp = d / "rescue.digest"
        try:
            if target.exists() and stamp.exists() and stamp.read_text().strip() == digest:
                return target
            return generate(d)
        except OSError as exc:  # read-only location: try the next
            errors.append(f"{d}: {exc}")
    raise RuntimeError("cannot generate the rescue dialect: " + "; ".join(errors))


def _load():
    path = _module_path()
    spec = importlib.util.spec_from_file_location("mavlink_bridge._rescue_generated", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


rescue = _load()
"""The generated dialect module (pymavlink API: `rescue.MAVLink`, `rescue.MAVLINK_MSG_ID_…`)."""
