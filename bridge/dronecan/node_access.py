"""The dronecan internals the fast DroneCAN paths need, each read in one function because dronecan offers no
public API for it (the rest of bridge.dronecan uses dronecan's public API only).
"""

from __future__ import annotations

import dronecan
from dronecan import transport


def classic_broadcaster(node: dronecan.node.Node) -> bool:
    """Whether ``node`` broadcasts classic CAN with no transfer hook and a node id: what
    ``classic_transfer_id`` asks before it takes an id (the same three internals), without taking one."""
    hooked = node._transfer_hook_dispatcher._hooks
    return not (getattr(node, "_send_canfd", True) or hooked or not node.node_id)


def classic_transfer_id(node: dronecan.node.Node, data_type_id: int) -> int | None:
    """The node's next transfer id of ``data_type_id`` when it broadcasts classic CAN with no transfer hook
    and a node id, so frames built outside it are what its ``broadcast`` would send; None otherwise (the
    node must encode: the caller uses ``node.broadcast``).

    Reads three Node internals: ``_send_canfd`` (dronecan has only the setter ``set_canfd``),
    ``_transfer_hook_dispatcher._hooks`` (``add_transfer_hook`` returns a remover; nothing tells whether a
    hook is set) and ``_next_transfer_id`` (the per-type counter ``broadcast`` uses: taking it keeps one
    transfer-id sequence whichever path sends).
    """
    if not classic_broadcaster(node):
        return None
    return node._next_transfer_id(data_type_id)


def transfer_id_counters(node: dronecan.node.Node) -> dict[int, int] | None:
    """The node's per-type transfer id counters (data type id -> next id, 0..31) when it broadcasts classic
    CAN with no transfer hook and a node id, else None: for a sender that reads the next id, frames with
    it, and stores the id after it (``(id + 1) & 0x1F``) only once the frames are good, as ``broadcast``
    would have taken it. Reads ``_next_transfer_ids`` (the ``defaultdict(int)`` behind
    ``_next_transfer_id``: one transfer-id sequence whichever path sends)."""
    if not classic_broadcaster(node):
        return None
    return node._next_transfer_ids


def message_payload(msg: object) -> bytes:
    """The DSDL payload bytes of message ``msg`` as a classic-CAN broadcast carries it (tail array
    optimisation, zero-padded to whole bytes), by dronecan's own encoder.

    Calls ``msg._pack``: dronecan's only public route to these bytes is building a ``transport.Transfer``,
    which also computes the data type signature (most of its cost) that a broadcast's frames do not carry.
    """
    bits = msg._pack(tao=True)  # type: ignore[attr-defined]
    if len(bits) & 7:
        bits += "0" * (8 - (len(bits) & 7))
    return bytes(transport.bytes_from_bits(bits))
