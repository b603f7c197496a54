"""Traced programs kept beside the compilation cache, so a repeated command does not trace.

JAX's compilation cache (which every command switches on, :mod:`rise_jax.cli.cache`) keys
a compiled program by its StableHLO, so a repeated command still traces and lowers its
rollout, about a second on a laptop CPU, only to find the key. :func:`compile_program` also keeps the traced program,
as JAX's serialized export (``jax.export``), in ``<cache>/rise-jax-programs/``, under a
key of everything tracing reads:

- the source of this package, and the versions of JAX, jaxlib and NumPy;
- JAX's configuration (float64 on or off, matmul precision, ...), ``XLA_FLAGS``, the
  backend and its devices;
- what the traced function closes over (the model, the controller's name, the settings),
  walked value by value: arrays by their bytes, never by their printed form;
- the arguments' tree, shapes, dtypes and weak types (their values are inputs).

A repeated command deserializes the export and compiles it, which the compilation cache
answers, without tracing. A closure it cannot key (a Python function, an object without
fields) is traced every time, as is everything when the cache is off. A file that does
not match its recorded sha256 or does not deserialize is deleted and traced again. The
folder keeps the :data:`KEEP` most recently used programs. The results are those of the
traced program: the export holds the same StableHLO (``tests/test_programs.py``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import hashlib
import importlib
import json
import os
from pathlib import Path

import jax
import jaxlib.version
import numpy as np
from jax import export

from rise_jax.files.output_files import PROGRAM_SUFFIX as SUFFIX
from rise_jax.files.output_files import PROGRAMS_FOLDER as FOLDER
from rise_jax.files.output_files import write_bytes

KEEP = 32  # programs kept; the least recently used beyond this are deleted
FORMAT = b"rise-jax traced program 1\n"
_PACKAGE = Path(__file__).resolve().parents[1]


class Unkeyable(TypeError):
    """A value :func:`program_key` cannot digest by content (the program is traced every time)."""


def programs_folder() -> Path | None:
    """``<compilation cache>/rise-jax-programs``, or None while JAX's compilation cache is off."""
    cache = jax.config.values.get("jax_compilation_cache_dir")
    if not cache or not jax.config.values.get("jax_enable_compilation_cache", True):
        return None
    return Path(cache) / FOLDER


def compile_program(jitted, args: tuple, closure, folder: Path | None = None):
    """``jitted.lower(*args).compile()``, without tracing when an earlier run kept the program.

    ``jitted``: a ``jax.jit`` function; ``closure``: everything it closes over that shapes
    the program (e.g. ``(model, controller, settings)``); ``folder``: default
    :func:`programs_folder`. Returns a compiled program called as ``compiled(*args)``.
    """
    folder = programs_folder() if folder is None else folder
    if folder is None:
        return jitted.lower(*args).compile()
    try:
        key = program_key(closure, args)
    except Unkeyable:
        return jitted.lower(*args).compile()
    file = folder / f"{key}{SUFFIX}"
    exported = _load(file)
    if exported is None:
        try:
            exported = export.export(jitted)(*args)
            types = _namedtuple_types(exported.in_tree) | _namedtuple_types(exported.out_tree)
            _register(types)
            payload = bytes(exported.serialize())
        except Exception:  # noqa: BLE001 - a program JAX cannot export is traced every time instead
            return jitted.lower(*args).compile()
        _store(file, types, payload)
    return jax.jit(exported.call).lower(*args).compile()


def program_key(closure, args: tuple) -> str:
    """The sha256 (hex) of what tracing ``args`` through a function closing over ``closure`` reads."""
    h = hashlib.sha256(FORMAT)
    h.update(_environment().encode())
    _digest(closure, h)
    leaves, tree = jax.tree.flatten(args)
    h.update(str(tree).encode())
    for leaf in leaves:
        aval = jax.typeof(leaf)
        h.update(f"{aval.shape}|{aval.dtype}|{getattr(aval, 'weak_type', False)};".encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _environment() -> str:
    config = sorted((k, v) for k, v in jax.config.values.items()
                    if isinstance(v, (bool, int, float, str, type(None))) and "cache" not in k)  # fmt: skip
    devices = [(d.platform, d.device_kind) for d in jax.devices()]
    return repr((_source_digest(), jax.__version__, jaxlib.version.__version__, np.__version__, config,
                 os.environ.get("XLA_FLAGS", ""), jax.default_backend(), devices, jax.process_count()))  # fmt: skip


def _digest(value, h) -> None:
    """Feed ``value`` to ``h`` by content; Unkeyable for what has no content to digest."""
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        h.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, enum.Enum):
        h.update(f"enum:{type(value).__qualname__}.{value.name};".encode())
    elif isinstance(value, (np.ndarray, np.generic, jax.Array)):
        array = np.asarray(value)
        h.update(f"array:{array.dtype.str}{array.shape};".encode())
        h.update(np.ascontiguousarray(array).tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(f"dataclass:{type(value).__module__}.{type(value).__qualname__}(".encode())
        for field in dataclasses.fields(value):
            h.update(f"{field.name}=".encode())
            _digest(getattr(value, field.name), h)
        h.update(b")")
    elif isinstance(value, tuple) and hasattr(value, "_fields"):  # a NamedTuple
        h.update(f"namedtuple:{type(value).__module__}.{type(value).__qualname__}(".encode())
        for name, item in zip(value._fields, value):
            h.update(f"{name}=".encode())
            _digest(item, h)
        h.update(b")")
    elif isinstance(value, (tuple, list, frozenset, set)):
        items = sorted(value, key=repr) if isinstance(value, (set, frozenset)) else value
        h.update(f"{type(value).__name__}[".encode())
        for item in items:
            _digest(item, h)
        h.update(b"]")
    elif isinstance(value, dict):
        h.update(b"dict{")
        for name in sorted(value, key=repr):
            _digest(name, h)
            _digest(value[name], h)
        h.update(b"}")
    else:
        raise Unkeyable(f"cannot key a {type(value).__qualname__} by its content")


def _namedtuple_types(tree) -> set[str]:
    """'module:qualname' of every NamedTuple node in the pytree structure ``tree``."""
    found, stack = set(), [tree]
    while stack:
        node = stack.pop()
        kind = node.node_data()[0] if node.node_data() is not None else None
        if isinstance(kind, type) and issubclass(kind, tuple) and hasattr(kind, "_fields"):
            found.add(f"{kind.__module__}:{kind.__qualname__}")
        stack.extend(node.children())
    return found


def _register(types) -> None:
    """Register each NamedTuple named 'module:qualname' for jax.export's (de)serialization, once."""
    for name in sorted(types):
        if name in _REGISTERED:
            continue
        module, _, qualname = name.partition(":")
        kind = importlib.import_module(module)
        for part in qualname.split("."):
            kind = getattr(kind, part)
        with contextlib.suppress(ValueError):  # registered already (by JAX or another caller)
            export.register_namedtuple_serialization(kind, serialized_name=name)
        _REGISTERED.add(name)


_REGISTERED: set[str] = set()


def _load(file: Path):
    """The export in ``file``, or None (absent; or damaged, then deleted)."""
    try:
        data = file.read_bytes()
    except OSError:
        return None
    digest, _, rest = data.partition(b"\n")
    types, _, payload = rest.partition(b"\n")
    try:
        if digest != hashlib.sha256(rest).hexdigest().encode():
            raise ValueError("content does not match its sha256")
        _register(json.loads(types))
        exported = export.deserialize(bytearray(payload))
    except Exception:  # noqa: BLE001 - any damage: trace the program again
        with contextlib.suppress(OSError):
            file.unlink()
        return None
    with contextlib.suppress(OSError):
        os.utime(file)  # most recently used
    return exported


def _store(file: Path, types: set[str], payload: bytes) -> None:
    """Write ``file`` (sha256, the NamedTuple types to register, the export) atomically, then
    drop the least recently used beyond KEEP (a failure only costs a trace next time)."""
    rest = json.dumps(sorted(types)).encode() + b"\n" + payload
    with contextlib.suppress(OSError):
        file.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(file, hashlib.sha256(rest).hexdigest().encode() + b"\n" + rest)
        kept = sorted(file.parent.glob(f"*{SUFFIX}"), key=lambda p: p.stat().st_mtime_ns, reverse=True)
        for old in kept[KEEP:]:
            old.unlink()
