"""The package's other calls: devices and the gradient checks, against the command's."""
import re

import magicvo
from conftest import cli


def test_devices_are_the_commands():
    devices = magicvo.devices()
    assert devices, "no OpenCL device"
    listing = cli("devices").stdout
    for d in devices:
        assert re.match(r"^\d+:\d+$", d.id) and d.name in listing and d.type in ("GPU", "CPU", "other")
        assert d.memory_bytes > 0 and isinstance(d.fp64, bool)


def test_gradcheck_of_a_layer_is_the_commands():
    rows = magicvo.gradcheck(layer="linear")
    assert rows and all(r["passed"] and r["conclusive"] for r in rows)
    assert {r["precision"] for r in rows} == {"double" if magicvo.devices()[0].fp64 else "float"}
    passed = int(re.search(r"(\d+) passed, 0 failed", cli("gradcheck", "--layer", "linear").stdout).group(1))
    assert len(rows) == passed
    floats = magicvo.gradcheck(layer="linear", float32=True)
    assert {r["precision"] for r in floats} == {"float"} and all(r["passed"] for r in floats)


def test_an_unknown_layer_is_refused():
    try:
        magicvo.gradcheck(layer="no_such_layer")
    except magicvo.Error as error:
        assert "no_such_layer" in str(error)
    else:
        raise AssertionError("no error")
