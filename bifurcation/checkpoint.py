"""Checkpoints of a continuation run: every accepted point, written so that a killed run resumes.

At each accepted point every rank writes its part of the state and tangent (its owned field
dofs) to `rank<r>-<slot>.npy`, atomically (a temporary file, then a rename); after a barrier,
rank 0 writes `checkpoint.json` (atomically too), which names the slot and holds everything
else a restart needs: the scalar unknowns, the parameter, the tangent's scalar parts, the next
step, the test-function values and the branch found so far. The two slots alternate, so a kill
while the new slot is written leaves the manifest pointing at the previous, complete one: the
last checkpoint is always whole, and nothing written before the kill is lost. Each branch point
found on the way gets its own `rank<r>-bp<i>.npy`, written once (its state, the tangent there
and its critical modes: what switching at it needs), so that a run resumed after any number of
branch points can still switch at each. A branch switched at one of them checkpoints into a
folder of its own below (`Checkpoint.child`) and resumes from its own last point.

Field dofs are stored in each rank's own numbering, which depends on the partition: a run
resumes on the number of ranks that wrote it (anything else is refused with a clear error).
"""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bifurcation import io
from bifurcation.errors import InputError

__all__ = ["Checkpoint", "Records", "add_resume_argument", "command_signature", "for_command"]

MANIFEST = "checkpoint.json"


class Checkpoint:
    """A checkpoint folder; `signature` (plain data) must match on resume: what defines the run."""

    def __init__(self, folder: Path | str, comm, signature: dict):
        self.folder = Path(folder)
        self.comm = comm
        self.signature = json.loads(io.dumps(signature))
        self.step = 0
        # the accepted points never change: each is encoded once, and the manifest, rewritten at
        # every point, splices their texts (encoding the whole branch each time made a run's
        # checkpointing grow with the square of its length: 38 s of a 55 s run of 240 points)
        self._encoded_points: list[str] = []

    @property
    def manifest(self) -> Path:
        return self.folder / MANIFEST

    def exists(self) -> bool:
        """Whether there is a checkpoint to resume (rank 0 decides for all)."""
        return bool(self.comm.bcast(self.manifest.exists() if self.comm.rank == 0 else None, root=0))

    def save(self, x, t, h: float, values, scale, branch) -> None:
        self.step += 1
        slot = self.step % 2
        owned = x.u.getLocalSize()
        fields = np.stack([x.u.getArray(readonly=True)[:owned], t.u.getArray(readonly=True)[:owned]])
        if self.comm.rank == 0:
            self.folder.mkdir(parents=True, exist_ok=True)
        self.comm.barrier()
        io.write_atomic(self.folder / f"rank{self.comm.rank}-{slot}.npy", lambda path: _save_npy(path, fields))
        self.comm.barrier()
        kept = self._save_branch_points(branch)
        if self.comm.rank == 0:
            encoded = self._encoded_points
            encoded.extend(io.dumps(asdict(point)) for point in branch.points[len(encoded):])
            data = {"step": self.step, "slot": slot, "ranks": self.comm.size, "signature": self.signature,
                    "x": {"s": x.s, "p": x.p}, "t": {"s": t.s, "p": t.p}, "h": h,
                    "values": list(values), "scale": list(scale), "branch_point_states": kept}
            members = {key: io.dumps(value) for key, value in data.items()}
            members["branch"] = _encoded_object({"points": "[" + ", ".join(encoded) + "]",
                                                 **{key: io.dumps(value) for key, value in _branch_record(branch).items()}})
            text = _encoded_object(members) + "\n"
            io.write_atomic(self.manifest, lambda path: path.write_text(text))
        self.comm.barrier()

    def _save_branch_points(self, branch) -> list[dict]:
        """Each branch point's state, tangent and critical modes (what switching there needs), written
        once, when it is found, to its own file; returns their scalar parts for the manifest."""
        kept = getattr(self, "_kept", None)
        if kept is None:
            kept = self._kept = []
        for index in range(len(kept), len(branch.branch_points)):
            point = branch.branch_points[index]
            if point.state is None:
                break
            vectors = [point.state.u, point.tangent.u, *(mode.u for mode in point.modes)]
            owned = point.state.u.getLocalSize()
            fields = np.stack([vec.getArray(readonly=True)[:owned] for vec in vectors])
            io.write_atomic(self.folder / f"rank{self.comm.rank}-bp{index}.npy", lambda path: _save_npy(path, fields))
            kept.append({"state": {"s": point.state.s, "p": point.state.p},
                         "tangent": {"s": point.tangent.s, "p": point.tangent.p},
                         "modes": [{"value": [mode.value.real, mode.value.imag], "s": mode.s} for mode in point.modes]})
        self.comm.barrier()
        return kept

    def child(self, name: str) -> "Checkpoint":
        """The checkpoint of a run that depends on this one (a branch switched at one of its points),
        in a folder of its own under this one, with the same signature."""
        return Checkpoint(self.folder / name, self.comm, self.signature)

    def load(self, system):
        """(x, t, h, values, scale, branch record) from the folder; the states in `system`'s layout."""
        from bifurcation.newton import State

        data = json.loads(self.manifest.read_text()) if self.comm.rank == 0 else None
        data = self.comm.bcast(data, root=0)
        if data["ranks"] != self.comm.size:
            raise InputError(f"--resume {self.folder}: the checkpoint was written by {data['ranks']} MPI rank(s); "
                             f"resume it on {data['ranks']}, not {self.comm.size} (field dofs are stored per rank)")
        if data["signature"] != self.signature:
            changed = sorted(key for key in set(data["signature"]) | set(self.signature)
                             if data["signature"].get(key) != self.signature.get(key))
            raise InputError(f"--resume {self.folder}: the checkpoint belongs to another run (differs in "
                             f"{', '.join(changed)}); resume with the options it was written with")
        fields = np.load(self.folder / f"rank{self.comm.rank}-{data['slot']}.npy")
        states = []
        for row, part in zip(fields, ("x", "t")):
            u = system.zero_state().u
            if row.size != u.getLocalSize():
                raise InputError(f"--resume {self.folder}: the checkpoint's mesh differs from this run's")
            _fill(u, row)
            states.append(State(u, np.array(data[part]["s"], dtype=float), data[part]["p"]))
        self.step = data["step"]
        record = data["branch"]
        if self.comm.rank == 0:  # the rank that writes the manifest
            self._encoded_points = [io.dumps(point) for point in record["points"]]
        self._kept = list(data["branch_point_states"])
        record["branch_point_states"] = [self._load_branch_point(system, index, scalars)
                                         for index, scalars in enumerate(self._kept)]
        return states[0], states[1], data["h"], data["values"], data["scale"], record

    def _load_branch_point(self, system, index: int, scalars: dict):
        """(state, tangent, modes) of branch point `index`, in `system`'s layout."""
        from bifurcation.eigen import Mode
        from bifurcation.newton import State

        vectors = []
        for row in np.load(self.folder / f"rank{self.comm.rank}-bp{index}.npy"):
            u = system.zero_state().u
            _fill(u, row)
            vectors.append(u)
        make = lambda u, part: State(u, np.array(part["s"], dtype=float), part["p"])
        modes = [Mode(complex(*mode["value"]), u, np.array(mode["s"], dtype=float))
                 for mode, u in zip(scalars["modes"], vectors[2:])]
        return make(vectors[0], scalars["state"]), make(vectors[1], scalars["tangent"]), modes


def _fill(u, values: np.ndarray) -> None:
    """A ghosted field vector's owned dofs from `values`, its ghosts updated."""
    from petsc4py import PETSc  # not at import: the 0D commands that take --resume never load PETSc

    u.getArray()[:] = values
    u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)


def _save_npy(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as handle:
        np.save(handle, array)


def _encoded_object(members: dict[str, str]) -> str:
    """The JSON text of an object whose members' values are JSON texts already."""
    return "{" + ", ".join(f"{json.dumps(key)}: {text}" for key, text in members.items()) + "}"


def _branch_record(branch) -> dict:
    """The branch's record less its points (the manifest holds those encoded once each)."""
    return {"events": [{"kind": e.kind, "test": e.test, "index": e.index, "parameter": e.parameter, "value": e.value,
                        "record": e.record, "iterations": e.iterations} for e in branch.events],
            "branch_points": [bp.as_record() for bp in branch.branch_points], "stop_reason": branch.stop_reason}


def add_resume_argument(parser) -> None:
    parser.add_argument("--resume", type=Path, metavar="DIR",
                        help="continue the run that was writing to DIR (killed or stopped) from its last point")


def command_signature(args) -> dict:
    """What defines a command's run: its options, less those that only say where and how to print, and
    --max-steps (a run stopped by it resumes with a larger one)."""
    skip = {"out", "json", "quiet", "resume", "run", "max_steps"}
    return {key: value for key, value in sorted(vars(args).items()) if key not in skip}


def for_command(out: Path | None, resume: Path | None, signature: dict) -> tuple[Path | None, "Checkpoint | None"]:
    """The output folder and checkpoint of a continuation command with --out / --resume.

    --resume DIR continues the run whose checkpoint is in DIR/checkpoint and writes to DIR; --out
    DIR alone starts afresh (an old checkpoint there is removed, so that it is never resumed by
    accident); neither: no checkpoint."""
    from bifurcation import io as _io

    comm = _io.world() or _SerialComm()
    if resume is not None:
        if out is not None and Path(out).resolve() != Path(resume).resolve():
            raise InputError(f"--resume {resume} writes to its own folder; drop --out {out} or make it the same")
        checkpoint = Checkpoint(Path(resume) / "checkpoint", comm, signature)
        if not checkpoint.exists():
            raise InputError(f"--resume {resume}: no checkpoint there ({checkpoint.manifest} is missing)")
        return Path(resume), checkpoint
    if out is None:
        return None, None
    checkpoint = Checkpoint(Path(out) / "checkpoint", comm, signature)
    if comm.rank == 0 and checkpoint.folder.exists():
        for manifest in checkpoint.folder.rglob(MANIFEST):  # the switched branches' as well
            manifest.unlink()
    comm.barrier()
    return Path(out), checkpoint


class _SerialComm:
    """The few collectives a checkpoint uses, for runs without mpi4py."""

    rank, size = 0, 1

    def barrier(self):
        pass

    def bcast(self, value, root=0):
        return value


class Records:
    """The finished pieces of a run (plain JSON-able records, by name) in a checkpoint folder's
    manifest, rewritten atomically as each piece is saved: a run killed between pieces resumes
    with the finished ones restored and the rest computed afresh (a run whose pieces are whole
    branches resumes branch by branch). `signature` as for `Checkpoint`."""

    def __init__(self, checkpoint: Checkpoint, resume: bool):
        self.checkpoint = checkpoint
        self.records: dict[str, dict] = {}
        comm = checkpoint.comm
        if resume:
            data = json.loads(checkpoint.manifest.read_text()) if comm.rank == 0 else None
            data = comm.bcast(data, root=0)
            if data.get("ranks") != comm.size:
                raise InputError(f"--resume {checkpoint.folder.parent}: the checkpoint was written by {data.get('ranks')} "
                                 f"MPI rank(s); resume it on that many, not {comm.size}")
            if data.get("signature") != checkpoint.signature:
                changed = sorted(key for key in set(data.get("signature", {})) | set(checkpoint.signature)
                                 if data.get("signature", {}).get(key) != checkpoint.signature.get(key))
                raise InputError(f"--resume {checkpoint.folder.parent}: the checkpoint belongs to another run (differs "
                                 f"in {', '.join(changed)}); resume with the options it was written with")
            self.records = dict(data.get("records", {}))
        self._write()

    def get(self, name: str) -> dict | None:
        """The record saved under `name`, or None."""
        return self.records.get(name)

    def save(self, name: str, record: dict) -> None:
        self.records[name] = json.loads(io.dumps(record))
        self._write()

    def _write(self) -> None:
        comm = self.checkpoint.comm
        if comm.rank == 0:
            self.checkpoint.folder.mkdir(parents=True, exist_ok=True)
            io.write_json(self.checkpoint.manifest, {"ranks": comm.size, "signature": self.checkpoint.signature,
                                                     "records": self.records})
        comm.barrier()
