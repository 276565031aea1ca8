import os
import shutil
import subprocess

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


@pytest.fixture(scope="session")
def uail_binary():
    """The `uail` command-line binary built from the root crate.

    Looked up in UAIL_BIN, then CARGO_TARGET_DIR/release, target/release, PATH.
    """
    candidates = []
    if os.environ.get("UAIL_BIN"):
        candidates.append(os.environ["UAIL_BIN"])
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))
    candidates.append(os.path.join(target, "release", "uail"))
    candidates.append(os.path.join(ROOT, "target", "release", "uail"))
    found = shutil.which("uail")
    if found:
        candidates.append(found)
    for c in candidates:
        if os.path.isfile(c) and os.access(c, os.X_OK):
            return c
    pytest.fail("the uail binary is not built: run `cargo build --release` at the repository root or set UAIL_BIN")
