"""Regenerate the shipped SUMO network ``data/fourway.net.xml`` with SUMO's own ``netconvert``.

The network is built from the plain-XML sources ``data/fourway.nod.xml`` and
``data/fourway.edg.xml`` (an unsignalised ``priority`` junction; the north-south road is the
major road). The output is committed as package data so that using the integration needs only
``libsumo``; this script documents how it was made and rebuilds it::

    python -m hmhs.integrations.sumo.netbuild            # rewrites data/fourway.net.xml
    python -m hmhs.integrations.sumo.netbuild --out X    # writes X instead

Needs the ``eclipse-sumo`` wheel (``pip install hmhs[sumo]``), which provides ``netconvert``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
from pathlib import Path

DATA = Path(__file__).with_name("data")

#: netconvert options: keep the source coordinates (no offset), no U-turn connections,
#: internal junction lanes on (they carry the junction geometry the conflict zones come from).
NETCONVERT_OPTIONS: tuple[str, ...] = (
    "--offset.disable-normalization", "true",
    "--no-turnarounds", "true",
    "--no-internal-links", "false",
    "--junctions.corner-detail", "5",
    "--default.lanewidth", "3.2",
)


def netconvert_path() -> str:
    """Path of SUMO's ``netconvert`` (from the ``eclipse-sumo`` wheel, else the ``PATH``)."""
    try:
        import sumo  # the eclipse-sumo wheel

        candidate = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
        if candidate.exists():
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("netconvert")
    if found is None:
        raise FileNotFoundError("netconvert: not found (pip install 'hmhs[sumo]' provides it)")
    return found


def build(out: Path) -> Path:
    """Run ``netconvert`` on the plain-XML sources and write the network to ``out``.

    ``netconvert`` runs in the data folder with relative file names, because it copies its
    options into the network's header: the shipped file names no folder of the machine it was
    built on.
    """
    out = Path(out).resolve()
    target = os.path.relpath(out, DATA) if out.parent == DATA.resolve() else str(out)
    cmd = [
        netconvert_path(),
        "--node-files", "fourway.nod.xml",
        "--edge-files", "fourway.edg.xml",
        "--connection-files", "fourway.con.xml",
        *NETCONVERT_OPTIONS,
        "--output-file", target,
    ]
    subprocess.run(cmd, check=True, capture_output=True, cwd=DATA)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DATA / "fourway.net.xml")
    args = parser.parse_args(argv)
    build(args.out)


if __name__ == "__main__":
    main()
