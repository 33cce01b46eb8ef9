"""Payload limits, defined once: what each resource accepts and what each process receives.

The same table sets three defences, so an oversized payload costs no service memory:
- the caller refuses to send it (``client.call``: a clear ``payload_too_large`` at once);
- the router drops it (``low_pass_filter`` per key, built by ``router_filters``) and never
  assembles a message larger than ``ROUTER_MAX_MESSAGE`` (``transport/link/rx/max_message_size``);
- each service's own session refuses messages over its largest legitimate one
  (``max_message_size``) and its handler checks the resource's limit before decoding.
"""

from __future__ import annotations

from grasp_bus import keys

KIB = 1024
MIB = 1024 * KIB

DEFAULT_REQUEST = 64 * KIB  # a request with no image or trajectory in it
FRAME = 1 * MIB  # a streamed or captured frame (224x224 rgb8 is 150 KB; --size is capped by it)
FRAMING = 64 * KIB  # key, attachment and message headers on top of a payload

# (service, resource) -> largest request payload in bytes
REQUEST: dict[tuple[str, str], int] = {
    ("sim", "execute"): 4 * MIB,  # 60,000 samples x 4 joints as msgpack floats is 2.3 MB
    ("detector", "detect"): 1 * MIB,
    ("detector", "detect-priority"): 1 * MIB,
    ("angle", "estimate"): 1 * MIB,
    ("angle", "reload"): 3 * MIB + 16 * KIB,  # a checkpoint (MAX_CHECKPOINT) and its fields
    ("planner", "grasp"): 64 * KIB,
}

# The largest message each process legitimately receives (requests, replies, subscriptions).
PROCESS: dict[str, int] = {
    "sim": 4 * MIB + FRAMING,
    "detector": FRAME + FRAMING,
    "angle": 3 * MIB + 16 * KIB + FRAMING,  # its largest input is a reload checkpoint
    "planner": FRAME + FRAMING,  # its largest input is a captured frame
    "operator": FRAME + FRAMING,
    "router": 4 * MIB + FRAMING,
}
ROUTER_MAX_MESSAGE = PROCESS["router"]


def request_limit(service: str, resource: str) -> int:
    """The request payload limit of one resource."""
    return REQUEST.get((service, resource), DEFAULT_REQUEST)


def process_limit(name: str) -> int:
    """The rx max_message_size of a process (unknown names get the router's, the largest)."""
    return PROCESS.get(name, ROUTER_MAX_MESSAGE)


def router_filters() -> list[dict]:
    """The router's per-key size filters (zenoh ``low_pass_filter``), one per limit class.

    Queries to a resource larger than its limit are dropped at the router; the caller's own
    check (``client.call``) has already told a well-behaved caller why.
    """
    by_size: dict[int, list[str]] = {}
    for (svc, res), limit in REQUEST.items():
        for k in (keys.key(svc, res), f"{keys.PREFIX}/{svc}/*/{keys.VERSION}/{res}"):
            by_size.setdefault(limit + FRAMING, []).append(k)
    filters = []
    for i, (size, exprs) in enumerate(sorted(by_size.items())):
        filters.append(
            {
                "id": f"grasp-size-{i}",
                "messages": ["query"],
                "flows": ["ingress", "egress"],
                "key_exprs": exprs,
                "size_limit": size,
            }
        )
    filters.append(
        {
            "id": "grasp-frames",
            "messages": ["put"],
            "flows": ["ingress", "egress"],
            "key_exprs": [keys.SIM_FRAME],
            "size_limit": FRAME + FRAMING,
        }
    )
    return filters
