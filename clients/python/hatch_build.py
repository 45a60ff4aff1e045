"""Build hook: generates the gRPC stubs of `bevtrack.v1` from proto/ with grpc_tools.protoc.

The stubs are written to a scratch directory and added to the wheel as
`bevtrack_client/_proto/`; they are never part of the source tree. The proto is copied to
`bevtrack_client/_proto/tracker.proto` under the include root, so the generated modules import
each other as `bevtrack_client._proto.…` without any rewriting; the proto package (and so every
message and service name on the wire) stays `bevtrack.v1`.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

PROTO = Path("bevtrack") / "v1" / "tracker.proto"
PACKAGE = Path("bevtrack_client") / "_proto"


def find_proto(root: Path) -> Path:
    """The API file: beside this file in an sdist, else in the repository two levels up."""
    for base in (root / "proto", root.parent.parent / "proto"):
        if (base / PROTO).is_file():
            return base / PROTO
    raise FileNotFoundError(
        f"{PROTO} not found under {root / 'proto'} or {root.parent.parent / 'proto'}: build "
        "bevtrack-client from clients/python of a bevtrack checkout, or from its sdist"
    )


def generate(proto: Path, out: Path) -> Path:
    """Runs protoc on `proto` and returns the directory holding the `bevtrack_client` stubs."""
    from grpc_tools import protoc

    include = out / "include"
    (include / PACKAGE).mkdir(parents=True)
    shutil.copyfile(proto, include / PACKAGE / "tracker.proto")
    generated = out / "generated"
    (generated / PACKAGE).mkdir(parents=True)
    argv = [
        "grpc_tools.protoc",
        f"-I{include}",
        f"--python_out={generated}",
        f"--pyi_out={generated}",
        f"--grpc_python_out={generated}",
        str(PACKAGE / "tracker.proto"),
    ]
    if protoc.main(argv) != 0:
        raise RuntimeError(f"grpc_tools.protoc failed on {proto}: {' '.join(argv)}")
    (generated / PACKAGE / "__init__.py").write_text('"""Generated from tracker.proto."""\n')
    return generated / PACKAGE


class StubsHook(BuildHookInterface):
    PLUGIN_NAME = "custom"

    def initialize(self, version: str, build_data: dict[str, Any]) -> None:
        self._scratch = tempfile.TemporaryDirectory(prefix="bevtrack-client-stubs-")
        stubs = generate(find_proto(Path(self.root)), Path(self._scratch.name))
        for path in sorted(stubs.iterdir()):
            if path.suffix in (".py", ".pyi"):
                build_data["force_include"][str(path)] = str(PACKAGE / path.name)

    def finalize(self, version: str, build_data: dict[str, Any], artifact_path: str) -> None:
        self._scratch.cleanup()
