"""A tuning run's output folder: its files, its checkpoint, and what a resume must match.

    history.csv           one row per iteration (``HISTORY_FIELDS``), rewritten every iteration
    best_gains.json       the best gains by held-out cost so far (the format ``--gains`` reads)
    checkpoint.json       what a resume needs besides arrays: the run's fingerprint (the
                          settings it was made with), iteration, history, best cost and
                          iteration, rollouts, wall time, RNG state, and the name and
                          sha256 of its arrays file
    checkpoint-<h>.npz    the arrays: z, the optimiser state's leaves, the best z, CMA-ES's
                          mean and covariance (``<h>``: the first 16 hex digits of its sha256)

Every file is written atomically (``rise_jax.files.output_files``: unique temporary file +
``os.replace``). The arrays file is written and fsynced first, under a name taken from its
content, then ``checkpoint.json``, also fsynced: that write is the commit point. Arrays
files the new json no longer names are removed after it, so a crash at any moment leaves a
``checkpoint.json`` whose arrays file exists and matches the hash it records.

JSON has no NaN or infinity: such numbers are stored as the strings "nan", "inf" and
"-inf" and read back as floats.

In a run of several processes (``rise_jax.batch.processes``) every process computes the
same iterates; only process 0 writes (``RunFiles(..., writer=False)`` in the others, which
still read a checkpoint to resume from, so the folder must be visible to every process).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import zipfile
from pathlib import Path

import jax
import numpy as np

from rise_jax.controllers.gains import save_gains
from rise_jax.files.output_files import CHECKPOINT_NAME, write_bytes, write_json, write_text

CHECKPOINT = CHECKPOINT_NAME  # the name rise_jax.files.output_files checks for --resume
FORMAT = 1
HISTORY_FIELDS = ("iteration", "rollouts", "train_loss", "heldout_cost", "best_heldout_cost", "eps", "wall_time_s")
_REQUIRED = ("fingerprint", "method", "iteration", "history", "best", "rollouts", "wall_time_s", "arrays")
# The settings group that changes how a rollout is computed but never what it computes
# (SimSettings.memory: the record flag, the gradient's checkpointing), and the controller
# settings the tuner sets itself (the sign, its width, the controller's period).
_NOT_FINGERPRINTED_GROUPS = ("memory",)
_SET_BY_TUNER = {"control.sign", "control.sign_eps", "control.dt"}


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed; the message says why and what to do (one line)."""


def has_checkpoint(out) -> bool:
    """True when ``out`` holds a checkpoint to resume (readable or not: loading says which)."""
    return os.path.lexists(Path(out) / CHECKPOINT)


def run_fingerprint(problem, config, param) -> dict:
    """The settings a checkpoint is valid for, as flat JSON values (``"loss.cvar_alpha"``, ...).

    Everything that changes the sequence of iterates is in it: controller, free gains and
    their shapes, frozen gains, bounds, initial gains, dtype, model and scenario (hashes of
    their numbers, and the scenario's name), the TuneConfig except ``iterations`` and,
    with ``revert_factor`` 0, ``eval_every`` (a resumed run may be extended, or evaluated
    more or less often; Adam's returns to the best iterate happen at evaluations), the
    uncertainty spec, the loss and the rollout settings under their flat names
    (``"settings.duration"``, ``"settings.control.filter_wn"``, ...) except the memory group
    (``SimSettings.memory``: how a rollout is computed, never what it computes) and the
    controller settings the tuner sets itself. Note that with ``lr_schedule="cosine"`` or an
    annealed ``eps`` the schedule spans ``iterations``, so extending such a run changes the
    remaining steps.
    """
    config_fields = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    config_fields.pop("iterations")
    if not config.revert_factor:  # with returns to the best iterate, when it evaluates changes the iterates
        config_fields.pop("eval_every")
    doc = {
        "controller": problem.controller,
        "free_gains": [f"{name}{list(param.shapes[name])}" for name in param.names],
        "frozen": sorted(param.frozen),
        "bounds": _bounds_hash(param),
        "initial_gains": _hash_leaves({k: problem.initial_gains[k] for k in sorted(problem.initial_gains)}),
        "dtype": str(np.asarray(param.initial_z).dtype),
        "model": _hash_leaves(_model_leaves(problem.model), problem.nominal),
        "scenario": getattr(problem, "scenario_name", ""),
        "scenario_data": _hash_leaves(problem.scenario),
        "family": "" if getattr(problem, "family", None) is None else _hash_leaves(problem.family[:2], _tool(problem.family)),
        **config_fields,
        **_flatten("uncertainty", dataclasses.asdict(problem.uncertainty)),
        **_flatten("loss", dataclasses.asdict(problem.loss)),
        **{k: v for k, v in _flatten("settings", problem.settings.as_dict(without=_NOT_FINGERPRINTED_GROUPS)).items()
           if k.removeprefix("settings.") not in _SET_BY_TUNER},
    }  # fmt: skip
    for key, owner in _FINGERPRINTED_WHEN_SET.items():
        source = config if owner == "config" else problem.loss
        name = key.removeprefix("loss.")
        default = next(f.default for f in dataclasses.fields(source) if f.name == name)
        if doc[key] == default:
            del doc[key]
    return json.loads(json.dumps(encode_numbers(doc)))  # the form it has after a round trip through the file


# Options whose default runs exactly as a run without the option: fingerprinted only when
# set, so a checkpoint that does not name them resumes under their defaults.
_FINGERPRINTED_WHEN_SET = {
    "selection_stream": "config",
    "count_evaluations": "config",
    "cma_restarts": "config",
    "loss.tool_weight": "loss",
}


class RunFiles:
    """The output folder of a run (module docstring)."""

    has_checkpoint = staticmethod(has_checkpoint)

    def __init__(self, out, controller: str, control: dict | None = None, writer: bool = True):
        # control: the gains files' "control" entry (rise_jax.controllers.gains.CONTROL_KEYS), the
        # command filter the gains are tuned with, so each file flies as it was tuned.
        # writer False: a process other than 0 of a multi-process run, which writes nothing.
        self.out, self.controller, self.control, self.writer = Path(out), controller, control, writer
        if writer:
            self.out.mkdir(parents=True, exist_ok=True)

    @property
    def checkpoint(self) -> Path:
        return self.out / CHECKPOINT

    def unreadable(self, why: str) -> CheckpointError:
        return CheckpointError(f"checkpoint {self.checkpoint} is unreadable ({why}); delete it and start without --resume")

    def write_history(self, history: list[dict]) -> None:
        if not self.writer:
            return
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=HISTORY_FIELDS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(history)
        write_text(self.out / "history.csv", buffer.getvalue())

    def write_best(self, gains: dict) -> None:
        if not self.writer:
            return
        save_gains(self.out / "best_gains.json", self.controller, gains, self.control)  # atomic

    def write_start(self, gains: dict) -> None:
        """start_gains.json: where the optimiser starts, after the control-rate restoration."""
        if not self.writer:
            return
        save_gains(self.out / "start_gains.json", self.controller, gains, self.control)

    def save_checkpoint(self, doc: dict, arrays: dict) -> None:
        """Arrays file first, then checkpoint.json (the commit point), both fsynced."""
        if not self.writer:
            return
        buffer = io.BytesIO()
        np.savez(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
        data = buffer.getvalue()
        digest = hashlib.sha256(data).hexdigest()
        name = f"checkpoint-{digest[:16]}.npz"
        write_bytes(self.out / name, data, fsync=True)
        write_json(self.checkpoint, encode_numbers({"format": FORMAT, **doc, "arrays": {"file": name, "sha256": digest}}), fsync=True)
        for old in self.out.glob("checkpoint-*.npz"):
            if old.name != name:
                with contextlib.suppress(OSError):
                    old.unlink()

    def load_checkpoint(self, fingerprint: dict) -> tuple[dict, dict]:
        """(document, arrays) of the checkpoint, after checking it was made with ``fingerprint``.

        Raises ValueError (one line) when there is no checkpoint, when it cannot be read
        (empty, truncated, not JSON, a folder in its place, arrays file missing or not
        matching its hash) and when its fingerprint differs, naming every differing field.
        """
        path, unreadable = self.checkpoint, self.unreadable
        if not has_checkpoint(self.out):
            raise CheckpointError(f"--resume: no checkpoint in {self.out}; run once without --resume first")
        if path.is_dir():
            raise unreadable("it is a folder")
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise unreadable(exc.strerror or type(exc).__name__) from None
        if not raw.strip():
            raise unreadable("the file is empty")
        try:
            doc = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise unreadable(f"not valid JSON: {getattr(exc, 'msg', exc)}") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise unreadable(f"not a tuning checkpoint of format {FORMAT}")
        missing = [key for key in _REQUIRED if key not in doc]
        if missing or not isinstance(doc["fingerprint"], dict) or not isinstance(doc["arrays"], dict):
            raise unreadable(f"missing entries: {', '.join(missing) or 'fingerprint or arrays'}")
        differences = fingerprint_differences(doc["fingerprint"], fingerprint)
        if differences:
            raise CheckpointError(
                f"--resume: the checkpoint in {self.out} was made with different settings: {', '.join(differences)}; "
                "rerun with the original settings or choose another --out"
            )
        name, digest = doc["arrays"].get("file"), doc["arrays"].get("sha256")
        if not isinstance(name, str) or Path(name).name != name or not name.endswith(".npz"):
            raise unreadable("it names no arrays file")
        try:
            data = (self.out / name).read_bytes()
        except OSError as exc:
            raise unreadable(f"its arrays file {name}: {exc.strerror or type(exc).__name__}") from None
        if hashlib.sha256(data).hexdigest() != digest:
            raise unreadable(f"its arrays file {name} does not match the sha256 recorded in it")
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {key: npz[key] for key in npz.files}
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            raise unreadable(f"its arrays file {name}: {exc}") from None
        return decode_numbers({k: v for k, v in doc.items() if k != "fingerprint"}), arrays


def fingerprint_differences(stored: dict, current: dict) -> list[str]:
    """``["method (adam -> cmaes)", "lr (0.05 -> 0.1)"]``: every field that differs, stored -> current."""
    out = []
    for key in list(stored) + [k for k in current if k not in stored]:
        old, new = stored.get(key, _MISSING), current.get(key, _MISSING)
        if old != new:
            out.append(f"{key} ({_show(old)} -> {_show(new)})")
    return out


_MISSING = object()


def _show(value) -> str:
    if value is _MISSING:
        return "not set"
    text = value if isinstance(value, str) else json.dumps(value)
    return text if len(text) <= 40 else "changed"


def encode_numbers(doc):
    """``doc`` with NaN / inf floats as strings (JSON has no such numbers); tuples as lists."""
    if isinstance(doc, dict):
        return {k: encode_numbers(v) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [encode_numbers(v) for v in doc]
    if isinstance(doc, (float, np.floating)):
        value = float(doc)
        return value if math.isfinite(value) else str(value)
    if isinstance(doc, np.integer):
        return int(doc)
    return doc


def decode_numbers(doc):
    """Inverse of :func:`encode_numbers` on documents whose strings are all numbers or names."""
    if isinstance(doc, dict):
        return {k: decode_numbers(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [decode_numbers(v) for v in doc]
    if doc in ("nan", "inf", "-inf"):
        return float(doc)
    return doc


def _flatten(prefix: str, doc: dict) -> dict:
    out = {}
    for key, value in doc.items():
        if isinstance(value, dict):
            out.update(_flatten(f"{prefix}.{key}", value))
        else:
            out[f"{prefix}.{key}"] = value
    return out


def _tool(family):
    """The numeric leaves of a family's [end_effector]: its arrays, plane, start angles and
    interpolation (as character codes)."""
    tool = getattr(family, "end_effector", None)
    if tool is None:
        return []
    path = tool.path
    arrays = [a for a in path if isinstance(a, np.ndarray)]
    words = [float(getattr(path, "normal", -1))] + [float(ord(c)) for c in getattr(path, "interpolation", "")]
    return [arrays, words, list(tool.theta0 or [])]


def _hash_leaves(*trees) -> str:
    """sha256 of the shapes and float64 bytes of every leaf (so float32 and float64 copies agree)."""
    h = hashlib.sha256()
    for tree in trees:
        for leaf in jax.tree.leaves(tree):
            a = np.ascontiguousarray(np.asarray(leaf, dtype=np.float64))
            h.update(repr(a.shape).encode())
            h.update(a.tobytes())
    return "sha256:" + h.hexdigest()


def _model_leaves(model) -> list:
    """The numbers of an ArmModel (a static dataclass, not a pytree), with those of the
    dataclasses it holds (its rotors); names and other text are not part of it."""
    leaves = []
    for f in dataclasses.fields(model):
        value = getattr(model, f.name)
        if dataclasses.is_dataclass(value):
            leaves.append(_model_leaves(value))
        elif value is not None and not isinstance(value, str):
            leaves.append(value)
    return leaves


def _bounds_hash(param) -> str:
    """Bounds to 12 significant digits: floors computed from draws (--enforce-lemma2) may
    differ in their last bits between machines, and that is not a different run."""
    values = []
    for name in param.names:
        upper = param.bounds[name].upper
        values.append([float(f"{v:.12g}") for v in param.lower(name)] + [math.nan if upper is None else float(upper)])
    return _hash_leaves(values)
