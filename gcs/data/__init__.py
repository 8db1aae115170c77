"""The files that ship inside the package: scenarios, gains and example fleet configs.

    gcs/data/scenarios/<name>.toml     paper, arc, quadrants, map_small, explore, explore_300
    gcs/data/gains/<name>.toml         fleet, tuned, paper30, paper50, paper80
    gcs/data/fleet-<name>.toml         sim, sim-map, ardupilot

Read through ``importlib.resources``, so an installed wheel finds them from
any directory (``deploy/scenarios``, ``deploy/gains`` and ``deploy/fleet-*.toml``
in a checkout are symlinks to these). A fleet config names its scenario and
gains relative to itself (``scenario = "scenarios/paper.toml"``), which
resolves the same here and through the deploy/ symlinks.

Every ``--scenario`` / ``--gains`` / ``--config`` option takes either a path
or a bundled name: ``scenario_path("paper")`` is the bundled paper scenario,
``scenario_path("my/run.toml")`` is that file. A bare name (no directory, may
end in ``.toml``) that is an existing file wins over the bundled one.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from gcs.errors import UsageError


class DataError(UsageError):
    """A bundled name that does not exist (exit code 2); the message lists the names there are."""


#: The bundled gains `gcs simulate` and `gcs run` use when none are named (gcs/data/gains/fleet.toml: the
#: best general set shipped, docs/scenario_grid.md); the paper's Table III is ``--gains paper50`` /
#: ``gains = "gains/paper50.toml"``.
DEFAULT_GAINS_NAME = "fleet"

#: kind -> (folder inside gcs/data, file-name prefix)
_KINDS = {"scenario": ("scenarios", ""), "gains": ("gains", ""), "config": ("", "fleet-")}


def data_dir() -> Path:
    """gcs/data as a file-system path (the package is always installed unzipped)."""
    root = resources.files(__name__)
    path = Path(os.fspath(root)) if isinstance(root, os.PathLike) else None
    if path is None or not path.is_dir():
        raise RuntimeError(f"gcs.data is not on the file system ({root!r}); install the package unzipped")
    return path


def names(kind: str) -> tuple[str, ...]:
    """The bundled names of one kind ("scenario", "gains", "config"), sorted."""
    folder, prefix = _KINDS[kind]
    d = data_dir() / folder
    return tuple(sorted(p.name[len(prefix):-len(".toml")] for p in d.glob(f"{prefix}*.toml")))


def _resolve(kind: str, name_or_path: str | os.PathLike) -> Path:
    p = Path(name_or_path)
    s = os.fspath(name_or_path)
    if p.parent != Path(".") or p.is_file():
        return p                          # a path: the loader reports a missing or bad file
    folder, prefix = _KINDS[kind]
    stem = p.name[:-len(".toml")] if p.name.endswith(".toml") else p.name
    if stem.startswith(prefix) and (data_dir() / folder / f"{stem}.toml").is_file():
        stem = stem[len(prefix):]          # "fleet-sim" as well as "sim"
    bundled = data_dir() / folder / f"{prefix}{stem}.toml"
    if bundled.is_file():
        return bundled
    raise DataError(f"no {kind} file {s!r} and no bundled {kind} named {stem!r} "
                    f"(bundled: {', '.join(names(kind))})")


def scenario_path(name_or_path: str | os.PathLike) -> Path:
    """A scenario TOML: a path as given, or a bundled name ("paper", "arc", "quadrants", ...)."""
    return _resolve("scenario", name_or_path)


def gains_path(name_or_path: str | os.PathLike) -> Path:
    """A gains TOML: a path as given, or a bundled name ("fleet", "tuned", "paper50", ...)."""
    return _resolve("gains", name_or_path)


def config_path(name_or_path: str | os.PathLike) -> Path:
    """A fleet config TOML: a path as given, or a bundled name ("sim", "sim-map", "ardupilot")."""
    return _resolve("config", name_or_path)


def arg_type(kind: str):
    """An argparse ``type=`` for a path-or-bundled-name option: a bad name is an argparse error (exit 2)."""
    import argparse

    def convert(s: str) -> Path:
        try:
            return _resolve(kind, s)
        except DataError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    convert.__name__ = f"{kind} file or bundled name"
    return convert
