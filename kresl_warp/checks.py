"""Input checks shared by every command: numbers, seeds, output paths, what a file is, memory.

Each check raises :class:`~kresl_warp.errors.BadInput` with one line; the CLI prints it as
``error: ...`` and exits 2 (``kresl_warp.cli.common.guard``).
"""

from __future__ import annotations

import math
import os
import tempfile
import zipfile
from pathlib import Path

from kresl_warp.errors import BadInput

SEED_MAX = 2**32 - 1
"""Largest seed (numpy's legacy ``np.random.seed`` and torch both take [0, 2**32 - 1])."""


def _g(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def number(name: str, value, *, gt=None, ge=None, lt=None, le=None):
    """``value`` if it is a finite number within the given bounds; else :class:`BadInput`."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise BadInput(f"{name} needs a number, got {value!r}") from None
    if not math.isfinite(v):
        raise BadInput(f"{name} must be a finite number, got {value}")
    for ok, op, bound in ((gt is None or v > gt, ">", gt), (ge is None or v >= ge, ">=", ge),
                          (lt is None or v < lt, "<", lt), (le is None or v <= le, "<=", le)):
        if not ok:
            raise BadInput(f"{name} must be {op} {_g(bound)}, got {_g(value)}")
    return value


def seed(value: int, name: str = "--seed", count: int = 1) -> int:
    """One rule for every seed: an integer in [0, :data:`SEED_MAX`] (``count`` seeds from it)."""
    if not isinstance(value, int) or not 0 <= value <= SEED_MAX - (count - 1):
        top = SEED_MAX - (count - 1)
        raise BadInput(f"{name} must be an integer in [0, {top}], got {value}")
    return value


# ------------------------------------------------------------------------------------- outputs
def _probe_writable(target: Path, what: str) -> None:
    """The nearest existing folder above ``target`` must be a folder we can create files in."""
    a = target.parent if target.parent != target else target
    while not a.exists() and a != a.parent:
        a = a.parent
    if not a.is_dir():
        raise BadInput(f"{what} {target}: {a} is a file, not a folder")
    try:
        fd, tmp = tempfile.mkstemp(dir=a, prefix=".kresl-probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise BadInput(f"{what} {target}: cannot write in {a} ({exc.strerror or type(exc).__name__})") from None


def out_dir(path: Path, what: str = "--out") -> Path:
    """An output folder that exists as a writable folder or can be made: refused up front when a
    file stands there or above it, or its parent is read-only."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise BadInput(f"{what} {path} is a file; give a folder")
    _probe_writable(path / "x" if path.is_dir() else path, what)
    return path


def out_file(path: Path, force: bool, what: str = "--out") -> Path:
    """An output file: not a folder, not an existing file unless ``force``, in a writable place."""
    path = Path(path)
    if path.is_dir():
        raise BadInput(f"{what} {path} is a folder; give a file name")
    if path.exists() and not force:
        raise BadInput(f"{path} exists; pass --force to overwrite it")
    _probe_writable(path, what)
    return path


# ------------------------------------------------------------------------------ what a file is
def describe_file(path: Path) -> str:
    """What ``path`` is, in a few words: 'a folder', 'an empty file', 'a text file', 'a TorchScript
    archive', 'an ONNX model', 'a zip archive', 'a binary file' (only the first bytes and the zip
    directory are read; nothing is unpickled)."""
    path = Path(path)
    if path.is_dir():
        return "a folder"
    if not path.exists():
        return "missing"
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError as exc:
        return f"unreadable ({exc.strerror})"
    if not head:
        return "an empty file"
    if zipfile.is_zipfile(path):
        try:
            with zipfile.ZipFile(path) as z:
                names = z.namelist()
        except (OSError, zipfile.BadZipFile):
            return "a damaged zip archive"
        if any(n.endswith("/constants.pkl") for n in names):
            return "a TorchScript archive"
        if any(n.endswith("/data.pkl") for n in names):
            return "a torch checkpoint"
        if names and all(n.endswith(".npy") for n in names):
            return "a NumPy .npz archive"
        return "a zip archive"
    if head.startswith(b"PK"):
        return "a truncated zip archive"
    if path.suffix.lower() == ".onnx" or b"onnx" in head[:64].lower() or b"pytorch" in head[:64].lower():
        return "an ONNX model"
    try:
        head.decode("utf-8")
        return "a text file"
    except UnicodeDecodeError:
        return "a binary file"


def require_file(path: Path, what: str, expected: str, inside: str | None = None) -> Path:
    """``path`` must be a file: a missing one is '``what`` PATH not found'; a folder (or anything
    else) says what it is and what was expected, naming ``path/inside`` when that file is there."""
    path = Path(path)
    if not path.exists():
        raise BadInput(f"{what} {path} not found")
    if not path.is_file():
        hint = f"; pass {path / inside}" if inside and (path / inside).is_file() else ""
        raise BadInput(f"{what} {path} is {describe_file(path)}, not a file; expected {expected}{hint}")
    return path


def unreadable(path: Path, what: str, expected: str, exc: BaseException | None = None) -> BadInput:
    """The one-line error for a file that does not load as ``what``: what the file is instead and
    what was expected (and the loader's reason where the file does look like one)."""
    kind = describe_file(path)
    why = ""
    if exc is not None and kind in ("a torch checkpoint", "a binary file"):
        first = (str(exc).strip().splitlines() or [""])[0][:100]
        why = f" ({type(exc).__name__}: {first})" if first else f" ({type(exc).__name__})"
    return BadInput(f"{path} is not a readable {what}: it is {kind}{why}; expected {expected}")


# ------------------------------------------------------------------------------------- memory
MEMORY_LIMIT_ENV = "KRESL_MEMORY_LIMIT_BYTES"
"""Environment variable that lowers the memory a request may use (bytes), e.g. for tests."""
WORLD_BYTES_PER_ENV = 160_000
"""Host memory of one env of a :class:`~kresl_warp.sim.World` (Newton model, MuJoCo data, our
buffers): peak RSS growth measured on the CPU, 143 kB/env at 1,024 envs and 110 kB at 4,096,
rounded up."""
GRID_BYTES_PER_POINT = 512
"""Memory of one heightfield grid point from sampling to mesh export: measured 330-370 B on
perlin, bumps and training_mix (770 B on a small sinusoidal), rounded up."""
SAMPLES_PER_TARGET = 2200
"""Samples ``kresl collect`` logs per target (500 targets: 1.08-1.11 M samples)."""
BYTES_PER_SAMPLE = 3 * 164
"""One collected sample (37 floats, 3 ints, 4 bytes) held three times: rows, joined, kept."""
ROLLOUT_BYTES_PER_STEP = 640
"""PPO rollout storage per env-step of a rollout (observations, actions, mean, std, values, returns...)."""


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024.0
    return f"{n:.3g} PiB"  # pragma: no cover


def _host_available() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return 1 << 62  # unknown: no limit


def available_bytes(device: str = "cpu") -> tuple[int, str]:
    """(bytes a request may use on ``device``, where that number comes from): available host RAM
    for 'cpu', free GPU memory for 'cuda:N', lowered by ``$KRESL_MEMORY_LIMIT_BYTES``."""
    have, where = _host_available(), "available RAM"
    if str(device).startswith("cuda"):
        import warp as wp

        have, where = int(wp.get_device(device).free_memory), f"free memory on {device}"
    text = os.environ.get(MEMORY_LIMIT_ENV)
    if text:
        try:
            limit = int(float(text))
        except ValueError:
            raise BadInput(f"${MEMORY_LIMIT_ENV} must be a number of bytes, got {text!r}") from None
        if limit < have:
            have, where = limit, f"${MEMORY_LIMIT_ENV}"
    return have, where


def memory(what: str, need: float, device: str = "cpu") -> None:
    """Refuse a request whose estimated memory ``need`` (bytes) does not fit ``device`` (and, for
    CUDA, the host too: Newton builds the model there first)."""
    for dev in ("cpu", device) if str(device).startswith("cuda") else ("cpu",):
        have, where = available_bytes(dev)
        if need > have:
            raise BadInput(f"{what} needs about {_fmt_bytes(need)} of memory, more than the {_fmt_bytes(have)} "
                           f"of {where}; ask for less")


def world_bytes(envs: int) -> int:
    """Estimated memory of a world of ``envs`` envs (:data:`WORLD_BYTES_PER_ENV` each)."""
    return int(envs) * WORLD_BYTES_PER_ENV


# -------------------------------------------------------------------------------- stale temps
def remove_stale_temps(folder: Path, recursive: bool = False) -> list[Path]:
    """Remove the hidden temp files that a save killed midway (SIGKILL) leaves in ``folder``:
    :func:`kresl_warp.config.atomic_write_via`'s ``.NAME.XXXXXXXX.tmpSUFFIX``, ``.NAME.tmp``
    and :func:`out_dir`'s probes. Call at the start of a command, before it writes there."""
    import re

    folder = Path(folder)
    if not folder.is_dir():
        return []
    pattern = re.compile(r"^\.(.+\.[A-Za-z0-9_]{8}\.tmp(\.[^.]+)?|.+\.tmp|kresl-probe-.+)$")
    removed = []
    for p in folder.rglob(".*") if recursive else folder.glob(".*"):
        if p.is_file() and pattern.match(p.name):
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed
