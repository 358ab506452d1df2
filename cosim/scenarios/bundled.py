"""The ten bundled urban maps ``city-0`` ... ``city-9``: procedural cities with fixed seeds.

They differ in street layout, building density and heights, site layout, GD count (20-50) and PD
range (within 0-50). ``sumo_scenarios/BUNDLED.json`` records the SUMO version they were built with
and a SHA-256 per file; ``cosim scenario build bundled`` regenerates them and ``--check`` verifies
that a fresh build reproduces the committed bytes. Sites go to ``opencellid_data/<name>.csv``.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path

from cosim.errors import CosimError
from cosim.scenarios.city import CityParams, HeightDist, build_city
from cosim.scenarios.scenario_files import BuildReport

MANIFEST = "BUNDLED.json"

_LN = HeightDist  # short alias for the table below

#: name -> parameters; change a row and run ``cosim scenario build bundled`` to rebuild that map
BUNDLED: dict[str, CityParams] = {
    "city-0": CityParams(seed=0, layout="grid", block_m=(120, 120), density=0.75,
                         heights=_LN("lognormal", 18, 0.45, 4, 90), sites=6, site_layout="hex",
                         gd_count=30, pd_min=0, pd_max=50),
    "city-1": CityParams(seed=1, layout="grid", block_m=(160, 100), lanes=2, lot_m=(20, 40), density=0.6,
                         heights=_LN("lognormal", 12, 0.35, 4, 45), sites=5, site_layout="hex",
                         gd_count=20, pd_min=10, pd_max=40),
    "city-2": CityParams(seed=2, layout="perturbed", block_m=(110, 110), perturb_m=12, lot_m=(14, 28),
                         density=0.85, heights=_LN("lognormal", 24, 0.5, 6, 120), sites=8, site_layout="random",
                         gd_count=40, pd_min=0, pd_max=30),
    "city-3": CityParams(seed=3, layout="spider", spider_arms=8, spider_circles=4, lot_m=(18, 36), density=0.7,
                         heights=_LN("lognormal", 15, 0.4, 4, 60), sites=6, site_layout="hex",
                         gd_count=25, pd_min=20, pd_max=50),
    "city-4": CityParams(seed=4, layout="superblock", block_m=(100, 100), remove_frac=0.3, lot_m=(15, 30),
                         density=0.8, heights=_LN("lognormal", 30, 0.5, 8, 150), sites=9, site_layout="hex",
                         gd_count=50, pd_min=0, pd_max=50),
    "city-5": CityParams(seed=5, layout="grid", block_m=(200, 200), lanes=2, lot_m=(25, 45), density=0.5,
                         heights=_LN("lognormal", 9, 0.3, 3, 30), sites=4, site_layout="random",
                         site_min_height_m=8, gd_count=35, pd_min=5, pd_max=25),
    "city-6": CityParams(seed=6, layout="spider", spider_arms=6, spider_circles=5, lot_m=(16, 30), density=0.8,
                         heights=_LN("lognormal", 20, 0.45, 5, 80), sites=7, site_layout="random",
                         gd_count=45, pd_min=0, pd_max=50),
    "city-7": CityParams(seed=7, layout="perturbed", block_m=(140, 140), perturb_m=15, lanes=2, lot_m=(20, 38),
                         density=0.65, heights=_LN("uniform", 0, 0, 6, 40), sites=6, site_layout="hex",
                         gd_count=30, pd_min=25, pd_max=50),
    "city-8": CityParams(seed=8, layout="superblock", block_m=(130, 130), remove_frac=0.35, lot_m=(18, 32),
                         density=0.9, heights=_LN("lognormal", 40, 0.4, 10, 160), sites=10, site_layout="hex",
                         gd_count=22, pd_min=0, pd_max=20),
    "city-9": CityParams(seed=9, layout="grid", block_m=(90, 140), lot_m=(14, 26), density=0.7,
                         heights=_LN("lognormal", 14, 0.5, 4, 70), sites=5, site_layout="random",
                         gd_count=28, pd_min=10, pd_max=50),
}


def default_root() -> Path:
    """The folder holding ``sumo_scenarios/`` and ``opencellid_data/``: the source tree, else the cwd."""
    src = Path(__file__).resolve().parents[2]
    return src if (src / "sumo_scenarios").is_dir() else Path.cwd()


def sumo_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    for pkg in ("eclipse-sumo", "libsumo"):
        try:
            return version(pkg)
        except PackageNotFoundError:
            continue
    return "unknown"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def build_one(name: str, root: Path) -> BuildReport:
    """Build bundled map ``name`` under ``root`` (``sumo_scenarios/<name>``, ``opencellid_data/<name>.csv``)."""
    if name not in BUNDLED:
        raise CosimError(f"no bundled map {name!r} (known: {', '.join(BUNDLED)})", field="--only")
    p = BUNDLED[name]
    return build_city(root / "sumo_scenarios" / name, p, name=name,
                      cells_csv=root / "opencellid_data" / f"{name}.csv",
                      description=f"bundled procedural city {name} ({p.layout} layout, seed {p.seed})")


def file_hashes(report: BuildReport, root: Path) -> dict[str, str]:
    return {f.resolve().relative_to(root.resolve()).as_posix(): _sha(f) for f in report.files}


def build_bundled(root: Path | None = None, names: list[str] | None = None) -> list[BuildReport]:
    """(Re)build bundled maps and update the manifest."""
    root = root or default_root()
    names = names or list(BUNDLED)
    man_path = root / "sumo_scenarios" / MANIFEST
    manifest = json.loads(man_path.read_text()) if man_path.is_file() else {"maps": {}}
    reports = []
    for n in names:
        r = build_one(n, root)
        manifest["maps"][n] = file_hashes(r, root)
        reports.append(r)
    manifest["sumo"] = sumo_version()
    manifest["maps"] = dict(sorted(manifest["maps"].items()))
    man_path.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return reports


def read_manifest(root: Path | None = None) -> dict:
    root = root or default_root()
    path = root / "sumo_scenarios" / MANIFEST
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CosimError("no manifest of the bundled maps (run `cosim scenario build bundled`)", file=path) from None


def check_bundled(root: Path | None = None, names: list[str] | None = None) -> list[str]:
    """Problems found: committed files that differ from the manifest, and fresh builds (in a temporary
    folder) that differ from it. Empty = the bundled maps are what their seeds produce."""
    root = root or default_root()
    manifest = read_manifest(root)
    problems = []
    for n in names or list(BUNDLED):
        for rel, sha in manifest["maps"].get(n, {}).items():
            f = root / rel
            if not f.is_file():
                problems.append(f"{rel}: missing")
            elif _sha(f) != sha:
                problems.append(f"{rel}: committed file differs from the manifest")
    if manifest.get("sumo") != sumo_version():
        problems.append(f"built with SUMO {manifest.get('sumo')}, installed {sumo_version()}: "
                        "fresh builds not compared")
        return problems
    with tempfile.TemporaryDirectory(prefix="cosim-bundled-") as tmp:
        t = Path(tmp)
        (t / "sumo_scenarios").mkdir()
        for n in names or list(BUNDLED):
            got = file_hashes(build_one(n, t), t)
            want = manifest["maps"].get(n, {})
            for rel in sorted(set(got) | set(want)):
                if got.get(rel) != want.get(rel):
                    problems.append(f"{rel}: a fresh build from seed {BUNDLED[n].seed} differs")
    return problems
