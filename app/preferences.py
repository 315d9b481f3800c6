"""User preferences: recent studies, last folders, window layout — never study data.

Consumes and produces ``preferences.json`` in the user's config folder (``FACELAB_CONFIG_DIR``
when that environment variable is set, which the tests always do). The file is versioned
JSON; :data:`MIGRATIONS` turns an older version into the current one, and a file written by a
newer facelab is left alone (read as defaults, never overwritten).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.core.atomic import write_text_atomic

log = logging.getLogger(__name__)

VERSION = 1
FILE_NAME = "preferences.json"
MAX_RECENT = 10


@dataclass(frozen=True)
class Preferences:
    """What facelab remembers about its user between sessions.

    Attributes
    ----------
    recent_studies
        Study folders, most recent first (absolute paths).
    last_folders
        Last folder used per purpose (``"open_study"``, ``"demo"`` …) → path.
    window_geometry, window_state
        ``QMainWindow.saveGeometry()`` / ``saveState()`` as hex text ("" for none).
    """
    recent_studies: tuple[str, ...] = ()
    last_folders: dict[str, str] = field(default_factory=dict)
    window_geometry: str = ""
    window_state: str = ""


def _from_v0(data: dict) -> dict:
    """Version 0 (unversioned) kept ``recent`` as a list and nothing else."""
    return {"version": 1, "recent_studies": list(data.get("recent", []))}


#: version found → function returning the data of the next version
MIGRATIONS: dict[int, Callable[[dict], dict]] = {0: _from_v0}


def config_dir() -> Path:
    """The folder preferences live in: ``$FACELAB_CONFIG_DIR``, else the platform's config dir."""
    override = os.environ.get("FACELAB_CONFIG_DIR")
    if override:
        return Path(override)
    if os.name == "nt":
        return Path(os.environ.get("APPDATA", Path.home() / "AppData" / "Roaming")) / "facelab"
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base) / "facelab"


def preferences_path() -> Path:
    """Path of the preferences file (it need not exist)."""
    return config_dir() / FILE_NAME


def migrate(data: dict) -> dict:
    """Bring preference data of any older version up to :data:`VERSION`.

    Raises
    ------
    ValueError
        When the data's version is newer than this facelab or has no migration.
    """
    version = data.get("version", 0)
    if not isinstance(version, int) or version > VERSION:
        raise ValueError(f"preferences version {version!r} is newer than this facelab ({VERSION})")
    while version < VERSION:
        if version not in MIGRATIONS:
            raise ValueError(f"no migration from preferences version {version}")
        data = MIGRATIONS[version](data)
        version = data["version"]
    return data


def _from_dict(data: dict) -> Preferences:
    recent = tuple(str(p) for p in data.get("recent_studies", []) if isinstance(p, str))
    folders = {str(k): str(v) for k, v in dict(data.get("last_folders", {})).items()}
    return Preferences(recent_studies=recent[:MAX_RECENT], last_folders=folders,
                       window_geometry=str(data.get("window_geometry", "")),
                       window_state=str(data.get("window_state", "")))


def load_preferences(path: str | os.PathLike | None = None) -> Preferences:
    """Read preferences; a missing, unreadable or newer file gives the defaults (logged)."""
    path = Path(path) if path is not None else preferences_path()
    if not path.exists():
        return Preferences()
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise ValueError("top level is not an object")
        return _from_dict(migrate(data))
    except (OSError, ValueError, TypeError) as error:
        log.warning("Ignoring preferences in %s: %s", path, error)
        return Preferences()


def _file_is_newer(path: Path) -> bool:
    try:
        version = json.loads(path.read_text(encoding="utf-8")).get("version", 0)
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(version, int) and version > VERSION


def save_preferences(preferences: Preferences, path: str | os.PathLike | None = None) -> bool:
    """Write preferences atomically; returns False (and logs) where it could not or should not.

    A file written by a newer facelab is never overwritten.
    """
    path = Path(path) if path is not None else preferences_path()
    if path.exists() and _file_is_newer(path):
        log.warning("Not saving preferences: %s was written by a newer facelab", path)
        return False
    data = {"format": "facelab-preferences", "version": VERSION, **dataclasses.asdict(preferences)}
    data["recent_studies"] = list(preferences.recent_studies)
    try:
        write_text_atomic(path, json.dumps(data, indent=2, ensure_ascii=False) + "\n")
    except OSError as error:
        log.warning("Could not save preferences to %s: %s", path, error)
        return False
    return True


def with_recent_study(preferences: Preferences, study: str | os.PathLike, *,
                      limit: int = MAX_RECENT) -> Preferences:
    """Return preferences with ``study`` first in the recent list (no duplicates, at most ``limit``)."""
    study = str(Path(study).resolve())
    recent = (study,) + tuple(p for p in preferences.recent_studies if p != study)
    return dataclasses.replace(preferences, recent_studies=recent[:limit])


def without_recent_study(preferences: Preferences, study: str | os.PathLike) -> Preferences:
    """Return preferences with ``study`` removed from the recent list."""
    study = str(Path(study).resolve())
    recent = tuple(p for p in preferences.recent_studies if p != study)
    return dataclasses.replace(preferences, recent_studies=recent)


def with_last_folder(preferences: Preferences, purpose: str, folder: str | os.PathLike) -> Preferences:
    """Return preferences remembering ``folder`` as the last one used for ``purpose``."""
    return dataclasses.replace(preferences,
                               last_folders={**preferences.last_folders, purpose: str(folder)})
