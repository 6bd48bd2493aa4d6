"""Where the shipped data lives: rig configs, their URDFs, Zenoh config templates, web assets.

The checkout keeps them in the top-level folders ``configs/`` and ``web_assets/``. The
wheel installs the same folders as the packages ``igbt_configs`` and ``igbt_web_assets``
(pyproject.toml maps them), so they are found through :mod:`importlib.resources` in a
checkout, an editable install and a plain wheel install alike, from any working folder.

Calibrations are written beside their rig config (``<rig>.calibration/``), which for a
shipped rig of an installed wheel would be inside site-packages: those go to the
user's config folder instead (:func:`user_data_dir`).
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from agents.errors import ConfigError

CONFIGS_PACKAGE = "igbt_configs"
WEB_ASSETS_PACKAGE = "igbt_web_assets"


_CHECKOUT = Path(__file__).resolve().parent.parent
_CHECKOUT_FOLDERS = {CONFIGS_PACKAGE: "configs", WEB_ASSETS_PACKAGE: "web_assets"}


def _folder(package: str) -> Path:
    try:
        root = resources.files(package)
    except ModuleNotFoundError:
        # a checkout run without installing it (PYTHONPATH=. python -m server.cli ...)
        folder = _CHECKOUT / _CHECKOUT_FOLDERS[package]
        if (_CHECKOUT / "pyproject.toml").is_file() and (folder / "__init__.py").is_file():
            return folder
        raise ConfigError(
            f"the package data {package!r} is not installed; reinstall igbt-teleop "
            "(pip install igbt-teleop, or `make venv` in a checkout)"
        ) from None
    path = Path(str(root))
    if not path.is_dir():  # a zipped install: every shipped file must be a real file for the tools
        raise ConfigError(f"{package} is not a folder on disk ({root}); install igbt-teleop unzipped")
    return path


def configs_dir() -> Path:
    """The shipped ``configs/`` folder (rig configs, ``urdf/``, ``zenoh/``)."""
    return _folder(CONFIGS_PACKAGE)


def web_assets_dir() -> Path:
    """The shipped ``web_assets/`` folder (logo, pictures)."""
    return _folder(WEB_ASSETS_PACKAGE)


def shipped_rigs() -> list[str]:
    """Names of the shipped rigs, e.g. ``['aloha', 'koch', ...]``."""
    return sorted(p.stem for p in configs_dir().glob("*.toml"))


def shipped_config(rig_name: str) -> Path:
    """The file of shipped rig ``rig_name`` (``configs/<rig>.toml``)."""
    path = configs_dir() / f"{rig_name}.toml"
    if not path.is_file():
        raise ConfigError(f"no shipped rig {rig_name!r}; shipped rigs: {', '.join(shipped_rigs()) or 'none'}")
    return path


def zenoh_template(name: str) -> Path:
    """A shipped Zenoh JSON5 template, e.g. ``zenoh_template('client-mtls.json5')``."""
    path = configs_dir() / "zenoh" / name
    if not path.is_file():
        names = sorted(p.name for p in (configs_dir() / "zenoh").glob("*.json5"))
        raise ConfigError(f"no shipped Zenoh config {name!r}; shipped: {', '.join(names)}")
    return path


def is_installed_data(path: str | Path) -> bool:
    """True for a file inside the shipped data of an installed (not checked-out) package:
    such files are read-only in spirit, whatever the file system allows."""
    root = configs_dir()
    try:
        Path(path).resolve().relative_to(root.resolve())
    except ValueError:
        return False
    return not (root.parent / "pyproject.toml").is_file()


def user_data_dir() -> Path:
    """Where igbt-teleop keeps a user's files that belong to no checkout (calibrations of
    shipped rigs): ``$IGBT_TELEOP_HOME``, else ``$XDG_CONFIG_HOME/igbt-teleop``, else
    ``~/.config/igbt-teleop``."""
    if os.environ.get("IGBT_TELEOP_HOME"):
        return Path(os.environ["IGBT_TELEOP_HOME"]).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base).expanduser() / "igbt-teleop"
