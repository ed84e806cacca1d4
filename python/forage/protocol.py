"""The shared-memory protocol as `forage-sim protocol` describes it.

Nothing about the layout is written down here: offsets, types, constants and service names all
come from the Rust side's own description (`forage_ipc::protocol::Description`), so the two can
not drift apart.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._binaries import binary

_DTYPES = {"u8": np.uint8, "u32": np.uint32, "u64": np.uint64, "f32": np.float32}


@dataclass(frozen=True)
class Section:
    """One section of a message: name, element type, byte offset, element count."""

    name: str
    dtype: np.dtype
    offset: int
    count: int

    def view(self, buffer: np.ndarray) -> np.ndarray:
        """This section of the message bytes `buffer`, as a typed view (no copy)."""
        size = self.dtype.itemsize * self.count
        return buffer[self.offset : self.offset + size].view(self.dtype)


def _sections(entries: list[dict[str, Any]]) -> dict[str, Section]:
    return {
        e["name"]: Section(e["name"], np.dtype(_DTYPES[e["dtype"]]).newbyteorder("<"), e["offset"], e["count"])
        for e in entries
    }


@dataclass(frozen=True)
class Protocol:
    """The protocol of one batch shape."""

    magic: int
    version: int
    align: int
    action_dims: int
    arenas: int
    height: int
    width: int
    header: np.dtype
    kinds: dict[str, int]
    reject_reasons: dict[str, int]
    flags: dict[str, int]
    step_len: int
    step_sections: dict[str, Section]
    action_len: int
    action_sections: dict[str, Section]
    services: dict[str, str]
    roles: dict[str, str]

    @staticmethod
    def describe(num_envs: int, sim: str | None = None) -> "Protocol":
        """Runs `forage-sim protocol --envs N` and reads its answer."""
        out = subprocess.run(
            [sim or binary("forage-sim"), "protocol", "--envs", str(num_envs)],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        return Protocol.from_json(json.loads(out))

    @staticmethod
    def from_json(d: dict[str, Any]) -> "Protocol":
        fields = d["header"]
        header = np.dtype(
            {
                "names": [f["name"] for f in fields],
                "formats": [
                    (np.dtype(_DTYPES[f["dtype"]]).newbyteorder("<"), (f["count"],))
                    if f["count"] > 1
                    else np.dtype(_DTYPES[f["dtype"]]).newbyteorder("<")
                    for f in fields
                ],
                "offsets": [f["offset"] for f in fields],
                "itemsize": d["align"],
            }
        )
        return Protocol(
            magic=d["magic"],
            version=d["version"],
            align=d["align"],
            action_dims=d["action_dims"],
            arenas=d["arenas"],
            height=d["height"],
            width=d["width"],
            header=header,
            kinds=dict(d["kinds"]),
            reject_reasons=dict(d["reject_reasons"]),
            flags=dict(d["flags"]),
            step_len=d["step_len"],
            step_sections=_sections(d["step_sections"]),
            action_len=d["action_len"],
            action_sections=_sections(d["action_sections"]),
            services=dict(d["services"]),
            roles=dict(d["roles"]),
        )

    def service(self, role: str, run: str) -> str:
        """The service name of `role` (`steps`, `actions`...) in run `run`."""
        return self.services[role].replace("{run}", run)

    def read_header(self, buffer: np.ndarray) -> np.void:
        """The header at the start of the message bytes `buffer`."""
        return buffer[: self.align].view(self.header)[0]
