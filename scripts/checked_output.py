"""What the Python scripts share with the C++ tool's output path (lib/io/output_file.hpp): a file is
written to a temporary beside it (".<name>.tmp-<pid>") and renamed over its path only when it is
whole, so a failure leaves no half-written file and the previous one intact; weights are checked
finite before they are written. Errors end the script with a message naming the file, no traceback.
"""
import contextlib
import math
import os
import sys


def fail(message):
    sys.exit(f"error: {message}")


@contextlib.contextmanager
def output_file(path):
    """Yields a temporary path to write; on success it is synced and renamed over `path`."""
    folder = os.path.dirname(os.path.abspath(path))
    temporary = os.path.join(folder, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    try:
        os.makedirs(folder, exist_ok=True)
        yield temporary
        with open(temporary, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except OSError as error:
        with contextlib.suppress(OSError):
            os.remove(temporary)
        fail(f"{path}: not written ({error.strerror or error}); the file there is unchanged")
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(temporary)
        raise


def check_finite(name, tensor, source):
    """Fails naming the tensor and its source unless every value is finite."""
    import torch
    values = tensor.detach()
    if values.is_floating_point() and not bool(torch.isfinite(values).all()):
        bad = int((~torch.isfinite(values)).sum())
        fail(f"{source}: {name} holds {bad} non-finite value(s) (NaN or infinity); nothing written")


def positive_number(text):
    """argparse type: a finite number above zero (an eps of NaN folded NaN into every weight)."""
    value = float(text)
    if not math.isfinite(value) or value <= 0:
        import argparse
        raise argparse.ArgumentTypeError(f"must be a finite number above zero, got {text}")
    return value
