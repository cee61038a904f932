"""What one `skilltree sweep` runs, where, and how: `SweepConfig` (also its CLI flags)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal


@dataclass
class SweepConfig:
    """What one `skilltree sweep` runs, where, and how."""

    name: str = "sweep"
    """Sweep name: its folder under runs_root holds every cell and the aggregated results."""
    envs: tuple[str, ...] = ("minikitchen-mkbl",)
    """Environment presets to run (e.g. minikitchen-mkbl minikitchen-mlsh)."""
    tasks: tuple[str, ...] | None = None
    """Ordered subtasks every env is evaluated on instead of its preset's task (as `--tasks`
    of a run, e.g. --tasks "kettle,light switch,slide cabinet")."""
    methods: tuple[str, ...] = ("skilltree",)
    """Methods to run: skilltree, and the baselines spirl, vq-spirl, bc-sac, cart."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Run seeds; Table 1 reports mean +- std over these (the paper uses 5)."""
    method_seeds: tuple[str, ...] = ()
    """Seeds of one method instead of `seeds`, as METHOD=SEEDS with SEEDS a subset of `seeds`
    (e.g. bc-sac=100,101,102), for a method that needs fewer seeds than the others."""
    budget: str = "default"
    """Named compute budget of every cell: tiny (smoke test) or default."""
    runs_root: Path = Path("runs")
    """Folder holding the sweep folder."""
    config: Path | None = None
    """JSON or YAML file of overrides applied to every cell (nested like `Config`)."""
    overrides: tuple[str, ...] = ()
    """Overrides applied to every cell after the file, as KEY=VALUE (e.g. train.delta=2.0)."""
    backend: Literal["local", "ray"] = "local"
    """local: a process pool on this machine; ray: Ray tasks (needs the `ray` extra)."""
    workers: int | None = None
    """Cells run at once by the local pool (and CPUs of a local Ray instance); None = all cores."""
    start_method: Literal["fork", "spawn", "forkserver"] = "fork"
    """How the local pool starts workers; fork lets methods defined in scripts or tests run."""
    ray_address: str | None = None
    """Address of a running Ray cluster (`ray.init(address=...)`); None starts a local instance."""
    ray_cpus_per_cell: float = 1.0
    """CPUs Ray reserves for each cell."""
    threads_per_cell: int = 1
    """torch threads of every cell's stages (it replaces pretrain, train and baselines
    `num_threads`): cells run side by side, one per core, and extra threads only contend."""
    resume: bool = True
    """Continue a cell interrupted mid-stage from its last checkpoint instead of restarting it."""
    aggregate_only: bool = False
    """Run nothing: aggregate the cells already finished and write the tables and figure."""
    progress: bool = True
    """Show a progress bar over cells (cells themselves run without bars; see sweep.log)."""
    grid: tuple[str, ...] = ()
    """A hyperparameter search instead of one sweep: SAC settings as NAME=V1,V2,... (e.g.
    policy_lr=3e-4,1e-3,3e-3 alpha_init=0.1,1.0). Every combination is a trial, run as the
    sweep `<name>/trial<i>` with the values in each method's own section; search.md ranks the
    trials per method on validation start states. Run it on development seeds."""
    reuse_root: Path | None = None
    """Folder searched for finished task-independent stages (Stage 1, SPiRL's skills, BC) that
    a cell copies instead of recomputing; None = this sweep's folder. A search's trials use
    the search's folder, so every trial reuses the first one's skills."""
    protocol: str = "dev"
    """Short name of the protocol the cells follow (their seeds and evaluation start states),
    recorded in table.json so a table says how it was produced; dev = development runs."""

    @property
    def root(self) -> Path:
        """The sweep folder."""
        return Path(self.runs_root) / self.name

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["runs_root"] = str(self.runs_root)
        d["config"] = None if self.config is None else str(self.config)
        d["reuse_root"] = None if self.reuse_root is None else str(self.reuse_root)
        return d
