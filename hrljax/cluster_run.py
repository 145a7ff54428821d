"""One protocol run shared by the processes of a multi-machine run (:mod:`hrljax.cluster`).

The run's lanes ``0 .. n - 1`` (its experiments, or a grid's lanes) are cut into contiguous
ranges, one per process (:func:`hrljax.cluster.experiment_range`); a :class:`Share` is one
process's range. Given to :func:`hrljax.protocol.run_protocol` as ``share=``, it makes the
processes' local runs one run:

* every process runs its own lanes as an ordinary local run: no collective inside it, no
  host-side decision that another process must take the same way;
* checkpoints record the whole run's settings; at each sync point every process's rows (curves,
  counters, recordings, the state without its dataset buffers) go to process 0, which writes the
  one checkpoint a single process running every lane would write (its wall time aside);
* on resume process 0 reads that checkpoint (or refuses it, in words, on every process) and every
  process takes its own rows of it;
* at the end every process gets the whole run's results, rows in lane order.

Lane ``j`` of the run draws from its experiment's key only and its numbers do not depend on the
lanes beside it, so the rows are those of one process running all of them, bit for bit.
"""
from __future__ import annotations

from typing import Optional, Sequence

import jax
import numpy as np

from hrljax import cluster
from hrljax.blocks.base import restore_data, strip_data
from hrljax.checkpoint import CheckpointError
from hrljax.engine.advance import Recording
from hrljax.engine.lanes import experiment_ids_of
from hrljax.precision import HOST_FLOAT


class Share:
    """Process ``process_id``'s lanes of a run of ``n_experiments`` lanes shared by ``num_processes``.

    The run's lanes are experiments ``experiment_ids`` (default ``first_experiment + j``);
    ``record`` is the whole run's :class:`~hrljax.engine.advance.Recording` (its
    ``trajectory_experiments`` index the whole run's lanes). ``process_id`` / ``num_processes``
    default to this process's in the JAX distributed run.
    """

    def __init__(self, n_experiments: int, first_experiment: int = 0, experiment_ids: Optional[Sequence[int]] = None,
                 record: Optional[Recording] = None, process_id: Optional[int] = None,
                 num_processes: Optional[int] = None):
        self.process_id = cluster.process_id() if process_id is None else int(process_id)
        self.num_processes = cluster.process_count() if num_processes is None else int(num_processes)
        self.ranges = tuple(cluster.experiment_range(n_experiments, k, self.num_processes)
                            for k in range(self.num_processes))
        self.first, self.count = self.ranges[self.process_id]
        self.n_experiments = n_experiments
        self.first_experiment = first_experiment
        self.experiment_ids = None if experiment_ids is None else tuple(int(i) for i in experiment_ids)
        self.lane_ids = experiment_ids_of(n_experiments, first_experiment, self.experiment_ids)
        self.record = Recording() if record is None else record
        for i in self.record.trajectory_experiments:
            if not 0 <= i < n_experiments:
                raise ValueError(f"Recording.trajectory_experiments: {i} is not a lane of this run "
                                 f"(0..{n_experiments - 1})")

    # -- this process's lanes ------------------------------------------------------------------
    @property
    def local_first_experiment(self) -> int:
        """``first_experiment`` of this process's runner."""
        return self.first_experiment + self.first if self.experiment_ids is None else 0

    @property
    def local_experiment_ids(self) -> Optional[tuple]:
        """``experiment_ids`` of this process's runner (``None`` for consecutive experiments)."""
        return None if self.experiment_ids is None else self.experiment_ids[self.first:self.first + self.count]

    def _recorded(self, k: int) -> list:
        """Positions in ``record.trajectory_experiments`` of the lanes of process ``k``."""
        first, count = self.ranges[k]
        return [p for p, i in enumerate(self.record.trajectory_experiments) if first <= i < first + count]

    def local_record(self, record: Optional[Recording] = None) -> Recording:
        """``record`` (default the whole run's) for this process's runner: the trajectories of its
        own lanes, in local indices."""
        record = self.record if record is None else record
        mine = tuple(i - self.first for i in record.trajectory_experiments if self.first <= i < self.first + self.count)
        return record._replace(trajectory_experiments=mine)

    def local(self, n_experiments: int, first_experiment: int, experiment_ids, record) -> tuple:
        """``(n_experiments, first_experiment, experiment_ids, record)`` of this process's runner, from
        the whole run's (checked against this share's)."""
        ids = None if experiment_ids is None else tuple(int(i) for i in experiment_ids)
        if (n_experiments, first_experiment, ids) != (self.n_experiments, self.first_experiment, self.experiment_ids):
            raise ValueError(f"the share was made for {self.n_experiments} lanes from {self.first_experiment} "
                             f"(experiment_ids {self.experiment_ids}), not {n_experiments} from {first_experiment} "
                             f"(experiment_ids {ids})")
        if record is not None and tuple(record.trajectory_experiments) != tuple(self.record.trajectory_experiments):
            raise ValueError("the share was made for another Recording.trajectory_experiments than the run's")
        return (self.count, self.local_first_experiment, self.local_experiment_ids,
                None if record is None else self.local_record(record))

    def settings(self, local: dict) -> dict:
        """The whole run's checkpoint settings from this process's (its lanes -> all lanes)."""
        from hrljax.protocol import record_settings

        out = {**local, "experiments": self.n_experiments, "first_experiment": self.first_experiment}
        out.pop("experiment_ids", None)
        if self.experiment_ids is not None:
            out["experiment_ids"] = list(self.experiment_ids)
        if "record" in local:
            active = self.record.trajectory_experiments or self.record.fit_params
            out["record"] = record_settings(self.record if active else None)
        return out

    # -- rows of every process -----------------------------------------------------------------
    def _whole(self, state, tally: dict) -> tuple:
        """``(state, tally)`` of the whole run (numpy, PRNG keys as key data, process 0's wall time)
        from every process's (a collective call)."""
        rows = {k: v for k, v in tally.items() if k not in ("wall_s", "records")}
        parts = cluster.gather({"state": state, "rows": rows, "wall_s": np.asarray(tally["wall_s"])})
        whole = cluster.concat_rows([{"state": p["state"], "rows": p["rows"]} for p in parts])
        traj = tally["records"].get("trajectories")
        trajectories = self._merge_trajectories(cluster.gather_named({} if traj is None else {"t": traj}))
        records = {} if trajectories is None else {"trajectories": trajectories}
        return whole["state"], {**whole["rows"], "wall_s": parts[0]["wall_s"], "records": records}

    def _merge_trajectories(self, parts: list) -> Optional[np.ndarray]:
        """``[points, recorded lanes of the run, ...]`` from every process's ``[points, its recorded lanes, ...]``."""
        owned = [(self._recorded(k), p["t"]) for k, p in enumerate(parts) if "t" in p]
        if not owned:
            return None
        first = owned[0][1]
        out = np.full(first.shape[:1] + (len(self.record.trajectory_experiments),) + first.shape[2:], np.nan,
                      first.dtype)
        for positions, t in owned:
            out[:, positions] = t
        return out

    def _rows(self, tree):
        """This process's rows of the whole run's ``tree`` (every leaf has the lanes leading)."""
        return jax.tree_util.tree_map(lambda x: np.array(x[self.first:self.first + self.count]), tree)

    # -- the protocol's checkpoint hooks ---------------------------------------------------------
    def save(self, directory: str, campaign: str, settings: dict, point: int, state, tally: dict) -> None:
        """Process 0 writes the whole run's checkpoint of sync point ``point`` (``state`` without its
        dataset buffers; a collective call)."""
        from hrljax.protocol import _save

        whole_state, whole_tally = self._whole(state, tally)
        if self.process_id == 0:
            _save(directory, campaign, settings, point, whole_state, whole_tally)

    def resume(self, directory: str, campaign: str, settings: dict, fresh, tally: dict) -> tuple:
        """``(state, tally, point)`` of this process from the whole run's newest checkpoint in
        ``directory`` (read by process 0), or the fresh ones and ``None`` (a collective call)."""
        from hrljax.protocol import latest_checkpoint, read_checkpoint

        stripped = strip_data(fresh)
        template_state, template_tally = self._whole(stripped, tally)
        template = {"state": template_state, "progress": template_tally}
        loaded, header = template, {"point": None}
        if self.process_id == 0:
            prefix = latest_checkpoint(directory)
            if prefix is not None:
                try:
                    loaded, point = read_checkpoint(prefix, campaign, settings, template_state, template_tally)
                    header = {"point": point, "fits": {k: list(v.shape) for k, v in loaded["progress"]["fits"].items()}}
                except CheckpointError as err:
                    header = {"error": str(err)}
        header = cluster.broadcast_json(header)
        if "error" in header:
            raise CheckpointError(header["error"])
        if header["point"] is None:
            return fresh, tally, None
        if self.process_id != 0:  # the template's structure is the checkpoint's (fits are created lazily)
            loaded["progress"]["fits"] = {k: np.zeros(s, tally["J"].dtype) for k, s in header["fits"].items()}
        whole = cluster.broadcast(loaded)
        state = jax.tree_util.tree_map(_like, self._rows(whole["state"]), stripped)
        progress = whole["progress"]
        mine = {k: self._rows(v) for k, v in progress.items() if k not in ("wall_s", "records")}
        mine["wall_s"] = np.array(progress["wall_s"])
        mine["records"] = {}
        if "trajectories" in tally["records"]:
            mine["records"]["trajectories"] = np.array(progress["records"]["trajectories"][:, self._recorded(
                self.process_id)])
        return restore_data(state, fresh), mine, int(header["point"])

    # -- the results ---------------------------------------------------------------------------
    def results(self, res):
        """The whole run's :class:`~hrljax.protocol.Results` from this process's (on every process;
        ``state`` ``None``, wall and compile seconds the slowest process's)."""
        rows = cluster.gather_rows({"J": res.J, "L": res.L, "diverged": np.asarray(res.diverged, bool),
                                    "steps": np.asarray(res.steps)})
        times = cluster.gather({"wall": HOST_FLOAT.type(res.wall_s), "compile": HOST_FLOAT.type(res.compile_s)})
        records = self._merge_records(cluster.gather_named(dict(res.records or {})), res)
        return res._replace(J=rows["J"], L=rows["L"], diverged=rows["diverged"], steps=rows["steps"],
                            lane_steps=int(rows["steps"].sum()), state=None, records=records,
                            wall_s=float(max(t["wall"] for t in times)),
                            compile_s=float(max(t["compile"] for t in times)))

    def _merge_records(self, parts: list, res) -> Optional[dict]:
        if not any(parts):
            return None
        out = {"trajectory_points": next(p["trajectory_points"] for p in parts if p),
               "trajectory_experiments": np.asarray(self.record.trajectory_experiments,
                                                    np.dtype(res.precision.index))}
        trajectories = self._merge_trajectories([{"t": p["trajectories"]} if "trajectories" in p else {}
                                                 for p in parts])
        if trajectories is not None:
            out["trajectories"] = trajectories
        for name in sorted({k for p in parts for k in p if k.startswith("fits/")}):
            fits = [p[name] for p in parts]
            width = max(f.shape[1] for f in fits)
            out[name] = np.concatenate([np.pad(f, ((0, 0), (0, width - f.shape[1]), (0, 0)), constant_values=np.nan)
                                        for f in fits])
        return out


def _like(rows: np.ndarray, template):
    """``rows`` as a leaf like ``template`` (a jax array; PRNG keys wrapped again)."""
    import jax.numpy as jnp

    if isinstance(template, jax.Array) and jax.dtypes.issubdtype(template.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(jnp.asarray(rows), impl=jax.random.key_impl(template))
    return jnp.asarray(rows)
