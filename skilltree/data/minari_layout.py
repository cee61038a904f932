"""The on-disk layout SkillTree's Minari datasets share between writing and reading.

Datasets are ordinary Minari 0.5 hdf5 datasets, `<root>/<namespace>/<name>-vN/data/` holding
`metadata.json` and `main_data.hdf5`, so `minari.load_dataset(id)` reads them too (with
`MINARI_DATASETS_PATH=<root>`). What SkillTree adds travels inside the Minari layout:

- Per-step expert subtask labels and `Episode.extras` are episode `infos`. Minari's own collector
  stores infos with T + 1 entries (the reset info, then one per step), so we do the same:
  `infos["subtask"]` and `infos["extras"][name]` have T + 1 entries and entry 0, the reset, is a
  filler -1 (cast to the array's dtype); entry t + 1 belongs to action t. Loading drops entry 0.
- Subtask names, feature names and the caller's `extra_metadata` are stored in `metadata.json`
  under the key `"skilltree"` (Minari keeps unknown metadata keys).

`skilltree.data.minari_write` writes this layout, `skilltree.data.minari_read` reads it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from minari.dataset.minari_dataset import parse_dataset_id

from skilltree.errors import DatasetError

METADATA_KEY = "skilltree"
"""Key of SkillTree's own entry in Minari's `metadata.json`."""
FORMAT_VERSION = 1
"""Version of the layout described in the module docstring."""
INFO_FILLER = -1
"""Value of the reset entry (index 0) of the per-step infos we store."""
ID_PATTERN = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+$")
"""A well-formed dataset id: `(namespace/)name-vN`."""


def dataset_root() -> Path:
    """Where dataset ids resolve: `$MINARI_DATASETS_PATH` if set, else `./data/minari`.

    The default is relative to the current working directory (the project root when run from a
    checkout), not Minari's `~/.minari/datasets`, so a project's data stays with the project.
    Set `MINARI_DATASETS_PATH` to share one folder with plain `minari.load_dataset`.
    """
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env).absolute() if env else Path.cwd() / "data" / "minari"



def parse_id(dataset_id: str) -> str | None:
    """Return the namespace of a well-formed `(namespace/)name-vN` id; refuse anything else."""
    if not isinstance(dataset_id, str) or not ID_PATTERN.fullmatch(dataset_id):
        raise DatasetError(
            f"{dataset_id!r}: malformed dataset id, expected '(namespace/)name-vN'"
        )
    namespace, _, _ = parse_dataset_id(dataset_id)
    return namespace


def id_dir(root: Path, dataset_id: str) -> Path:
    return root.joinpath(*dataset_id.split("/"))


def display_path(path: Path) -> str:
    """Path relative to the working directory when it lies below it: shorter messages."""
    try:
        return str(path.absolute().relative_to(Path.cwd()))
    except ValueError:
        return str(path)
