"""Data that ships inside the wheel, found through :mod:`importlib.resources`
(the same in an editable checkout and in an installed wheel): the CAN matrix,
the Foxglove layouts and the sweep presets. In the repository ``hil/data``
holds symbolic links to the one copy of each (``dbc/``, ``deploy/foxglove/``);
the wheel carries the files themselves."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

DBC_NAME = "hil_vehicle.dbc"


def _data(*parts: str) -> Path:
    # resolved: in a checkout the link's target (dbc/...), so that every user
    # of the file names (and caches) the same path
    return Path(str(resources.files("hil").joinpath("data", *parts))).resolve()


def dbc_path() -> Path:
    """The project's CAN matrix (``dbc/hil_vehicle.dbc``)."""
    return _data(DBC_NAME)


def layout_path(name: str) -> Path:
    """A shipped Foxglove layout (``deploy/foxglove/NAME``)."""
    return _data("foxglove", name)


def layout_names() -> list[str]:
    return sorted(p.name for p in _data("foxglove").glob("*.json"))


def presets_dir() -> Path:
    """The folder of the shipped sweep presets (``hil/sweep/presets``)."""
    return Path(str(resources.files("hil").joinpath("sweep", "presets")))


def preset_names() -> list[str]:
    return sorted(p.stem for p in presets_dir().glob("*.toml"))


def preset_path(name: str) -> Path:
    """A shipped sweep preset by its name (``remark2-round``) or file name."""
    stem = name[:-5] if name.endswith(".toml") else name
    return presets_dir() / f"{stem}.toml"
