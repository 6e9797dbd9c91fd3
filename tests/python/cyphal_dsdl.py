"""The Cyphal DSDL for the tests' pycyphal peers, compiled once and put on sys.path.

Import this module before anything under pycyphal.application (which imports `uavcan.*`):

    import cyphal_dsdl            # compiles if needed, then sys.path has the generated packages
    import pycyphal, uavcan.node, reg.udral.service.common

Source: $HIL_CYPHAL_DSDL, else ../shared/third_party/cyphal-dsdl beside the repository (read
only; never copied into the tree). Output: $HIL_CYPHAL_PY, else target/cyphal-py in the
repository. It is compiled (about 6 s) only when the output is missing, or older than the
newest file of the source, or was made from another source folder or pycyphal version (a stamp
file says which). Two processes starting at once: an flock on `<output>.lock` makes the
second wait, and the compile goes into a temporary folder beside the output that is renamed
into place, so a killed compile never leaves a half-written output.

jsonable(x) is the scripts' shared JSON convention for NaN and infinities (strings).

Errors raise DsdlError with the folder and what is wrong; `python3 cyphal_dsdl.py` compiles
and prints the output folder (exit 0), or prints the error to stderr (exit 1).
"""
import fcntl
import json
import math
import os
import pathlib
import shutil
import sys
import tempfile

# pycyphal's default import hook would compile a missing namespace into ~/.pycyphal from
# $CYPHAL_PATH: a stale or foreign copy. Only the folder below is used.
os.environ.setdefault("PYCYPHAL_NO_IMPORT_HOOK", "1")

REPO = pathlib.Path(__file__).resolve().parents[2]
NAMESPACES = ("uavcan", "reg")
STAMP = "hil-stamp.json"


class DsdlError(Exception):
    pass


def source_dir():
    env = os.environ.get("HIL_CYPHAL_DSDL")
    return pathlib.Path(env) if env else REPO.parent / "shared" / "third_party" / "cyphal-dsdl"


def output_dir():
    env = os.environ.get("HIL_CYPHAL_PY")
    return pathlib.Path(env) if env else REPO / "target" / "cyphal-py"


def newest_mtime(src):
    """The newest mtime of any file or folder under the namespaces of src."""
    newest = 0.0
    for ns in NAMESPACES:
        root = src / ns
        if not root.is_dir():
            raise DsdlError(f"{root}: no DSDL namespace folder '{ns}' (set HIL_CYPHAL_DSDL?)")
        for dirpath, _dirs, files in os.walk(root):
            newest = max(newest, os.stat(dirpath).st_mtime)
            for f in files:
                newest = max(newest, os.stat(os.path.join(dirpath, f)).st_mtime)
    return newest


def wanted_stamp(src):
    import pycyphal

    return {
        "source": str(src.resolve()),
        "source_mtime": newest_mtime(src),
        "pycyphal": pycyphal.__version__,
    }


def is_fresh(out, stamp):
    try:
        have = json.loads((out / STAMP).read_text())
    except (OSError, ValueError):
        return False
    return have == stamp and all((out / ns / "__init__.py").is_file() for ns in NAMESPACES)


def compile_into(src, out, stamp):
    import pycyphal.dsdl

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=out.name + ".tmp.", dir=out.parent))
    try:
        pycyphal.dsdl.compile_all([src / ns for ns in NAMESPACES], output_directory=tmp)
        (tmp / STAMP).write_text(json.dumps(stamp))
        old = None
        if out.exists():
            old = pathlib.Path(tempfile.mkdtemp(prefix=out.name + ".old.", dir=out.parent))
            os.rename(out, old / "x")
        os.rename(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except Exception as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(e, OSError):
            raise DsdlError(f"{out}: compiling {src} failed: {e}") from e
        raise DsdlError(f"{src}: pycyphal could not compile the DSDL: {e}") from e


def jsonable(x):
    """The peers' JSON convention: floats JSON cannot hold become "NaN", "Infinity", "-Infinity"."""
    if isinstance(x, float) and not math.isfinite(x):
        return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    return x


def ensure():
    """Compile if needed, put the output first on sys.path; returns the output folder."""
    src, out = source_dir(), output_dir()
    stamp = wanted_stamp(src)
    if not is_fresh(out, stamp):
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(str(out) + ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not is_fresh(out, stamp):  # another process may have compiled it meanwhile
                compile_into(src, out, stamp)
    if str(out) not in sys.path:
        sys.path.insert(0, str(out))
    return out


if __name__ == "__main__":
    try:
        print(ensure(), flush=True)
    except DsdlError as e:
        print(f"cyphal_dsdl: {e}", file=sys.stderr, flush=True)
        sys.exit(1)
else:
    ensure()
