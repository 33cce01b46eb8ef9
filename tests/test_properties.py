"""Property-based tests (hypothesis) of every resource of every service, over a real bus.

A real router and real sim, detector (the served one: Faster R-CNN with its verifiers),
angle and planner processes; every resource each of them serves is a target (a test asks
each service for its resources and fails on one the targets leave out). Every case is a
payload of contract v3 that is invalid by construction (arbitrary bytes, wrong types,
missing and extra fields, non-finite numbers, wrong image sizes and encodings, cameras that
cannot have taken the image, boxes outside it, huge sizes, broken leases, checkpoint bytes
that are not a checkpoint of that input, unknown resources and versions). Each must end in
an error reply with a service-side code, never a timeout, zero replies, ``internal`` or a
successful reply; the service must keep serving (its ``health`` answers after every case)
and no motion may move the arm.

The CI share is ``--cases`` (default 300) spread over the resources; a long run is
``pytest tests/test_properties.py --cases 10000 -s``. The summary is one JSON line on stdout.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import math
import os
import pickle
import re
import time
from collections import Counter, defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import msgspec
import msgspec.inspect as mi
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from grasp_bus import keys, limits
from grasp_bus import messages as m
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages.perception import MAX_CAMERA_HEIGHT
from grasp_ops.testing import start_router, start_service
from grasp_runtime.client import call, call_retry
from grasp_runtime.config import make_config

os.environ.setdefault("MUJOCO_GL", "egl")

CALL_TIMEOUT = 5.0
# codes a service sends back: each is a clear refusal (internal is a handler crash)
SERVICE_CODES = {
    ErrorCode.BAD_REQUEST,
    ErrorCode.PAYLOAD_TOO_LARGE,
    ErrorCode.OUT_OF_LIMITS,
    ErrorCode.NOT_FOUND,
    ErrorCode.BUSY,
    ErrorCode.FAILED,
    ErrorCode.UNKNOWN_RESOURCE,
    ErrorCode.VERSION_MISMATCH,
}
UNKNOWN = "?"  # pseudo-resource: unknown resources and versions of a service

# (service, resource, request type, share of --cases)
TARGETS = [
    ("sim", "robot", m.TruthRequest, 0.5),
    ("sim", "reset", m.ResetRequest, 1.5),
    ("sim", "capture", m.CaptureRequest, 0.75),
    ("sim", "execute", m.ExecuteRequest, 2.5),
    ("sim", "gripper", m.GripperRequest, 1.0),
    ("sim", "truth", m.TruthRequest, 0.5),
    ("sim", "trace", m.TraceRequest, 0.5),
    ("sim", "stop", m.StopRequest, 0.5),
    ("sim", "state", m.StateRequest, 0.5),
    ("sim", "audit", m.AuditRequest, 0.5),
    ("sim", "health", m.HealthRequest, 0.5),
    ("detector", "detect", m.DetectRequest, 2.0),
    ("detector", "detect-priority", m.DetectRequest, 1.0),
    ("detector", "health", m.HealthRequest, 0.5),
    ("angle", "estimate", m.AngleRequest, 2.5),
    ("angle", "reload", m.ReloadRequest, 1.5),
    ("angle", "weights", m.WeightsRequest, 0.5),
    ("angle", "audit", m.AuditRequest, 0.5),
    ("angle", "health", m.HealthRequest, 0.5),
    ("planner", "grasp", m.GraspRequest, 1.25),
    ("planner", "health", m.HealthRequest, 0.5),
    ("sim", UNKNOWN, None, 0.25),
    ("detector", UNKNOWN, None, 0.25),
    ("angle", UNKNOWN, None, 0.25),
    ("planner", UNKNOWN, None, 0.25),
]
RESOURCES = {
    svc: sorted({r for s, r, _, _ in TARGETS if s == svc and r != UNKNOWN})
    for svc in ("sim", "detector", "angle", "planner")
}


def shares(total: int) -> list[int]:
    """Split ``total`` cases over TARGETS by weight (largest remainder, sums to total)."""
    weights = [w for *_, w in TARGETS]
    exact = [total * w / sum(weights) for w in weights]
    out = [int(x) for x in exact]
    order = sorted(range(len(exact)), key=lambda i: exact[i] - out[i], reverse=True)
    for i in order[: total - sum(out)]:
        out[i] += 1
    return out


def pytest_generate_tests(metafunc):
    if "target" not in metafunc.fixturenames:
        return
    total = metafunc.config.getoption("cases", 300)
    params = []
    for (svc, res, typ, _), n in zip(TARGETS, shares(total), strict=True):
        name = f"{svc}-{'unknown' if res == UNKNOWN else res}"
        # worst case ~3 s a case (a refused motion waits 1 s for its owner), never under 300 s
        mark = pytest.mark.timeout(max(300, int(120 + 3 * n)))
        params.append(pytest.param((svc, res, typ, n), id=name, marks=mark))
    metafunc.parametrize("target", params)


# --- the tally --------------------------------------------------------------------------

SUMMARY = {
    "cases": 0,
    "crashes": 0,
    "silent_successes": 0,
    "timeouts": 0,
    "wrong_codes": 0,  # a raw oversized payload answered with another code
    "by_resource": Counter(),
    "codes": Counter(),
}
FAILURES: dict[str, list[str]] = defaultdict(list)
KINDS: Counter = Counter()  # cases per corruption kind (printed after the summary)


def _short(value):
    if isinstance(value, (bytes, bytearray)):
        return value if len(value) <= 16 else f"<{len(value)} bytes {bytes(value[:8])!r}...>"
    if isinstance(value, dict):
        return {k: _short(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_short(v) for v in value[:6]] + (
            [f"...{len(value)} items"] if len(value) > 6 else []
        )
    return value


def _preview(payload: bytes) -> str:
    try:
        text = repr(_short(msgspec.msgpack.decode(payload)))
    except Exception:
        text = repr(payload[:120])
    return f"{len(payload)} B: {text[:300]}"


# --- the stack --------------------------------------------------------------------------


def _weights_dir() -> Path:
    spec = importlib.util.find_spec("grasp_angle")
    return Path(next(iter(spec.submodule_search_locations))) / "weights"


class _Run:
    """A pickle that would run a callable when loaded: ``weights_only`` must refuse it."""

    def __reduce__(self):
        return (os.getpid, ())


def bad_checkpoints(weights: Path) -> list[tuple[str, bytes, str]]:
    """(kind, checkpoint bytes, input) that a reload must refuse: not a checkpoint, not one
    of that input, or code to run."""
    rgb, binary = ((weights / f"angle_{i}.pt").read_bytes() for i in ("rgb", "binary"))
    junk = {
        "random": np.random.default_rng(1).bytes(4096),
        "zeros": bytes(1024),
        "pickle_not_a_checkpoint": pickle.dumps({"format": "nope", "input": "rgb"}),
        "pickle_runs_code": pickle.dumps(_Run()),
        "pickle_list": pickle.dumps([1, 2, 3]),
        "truncated": rgb[: len(rgb) // 2],
        "zip_header_only": rgb[:64],
    }
    out = [(k, b, i) for k, b in junk.items() for i in m.INPUTS]
    return out + [("other_input", binary, "rgb"), ("other_input", rgb, "binary")]


class PropStack:
    """A router and the four services, each process stopped by pid; a client session."""

    SPECS = [
        ("grasp_sim.main", "sim", ["--rate", "5", "--pace", "fast"]),
        ("grasp_detector.main", "detector", []),  # the served default: Faster R-CNN, verified
        ("grasp_angle.main", "angle", []),
        ("grasp_planner.main", "planner", ["--detect-timeout", "3"]),
    ]

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: dict[str, object] = {}
        self.endpoint, self.router = start_router(str(tmp / "router.log"))
        with ThreadPoolExecutor(len(self.SPECS)) as ex:
            futs = {
                name: ex.submit(start_service, mod, self.endpoint, name, args, str(tmp))
                for mod, name, args in self.SPECS
            }
        errors = []
        for name, fut in futs.items():
            try:
                self.procs[name] = fut.result()
            except Exception as err:
                errors.append(f"{name}: {err}")
        if errors:
            for proc in self.procs.values():
                proc.stop()
            self.router.stop()
            raise RuntimeError("could not start the stack:\n" + "\n".join(errors))
        self.session = zenoh.open(make_config(connect=[self.endpoint], connect_timeout=10))
        self.owner = keys.alive("operator", f"proptest-{os.getpid()}")
        self._token = self.session.liveliness().declare_token(self.owner)
        self.ctx = self._context()

    def _context(self) -> dict:
        desc = call_retry(self.session, keys.SIM_ROBOT, None, m.RobotDescription, timeout=10)
        frame = self.ctx_frame = call_retry(
            self.session, keys.SIM_CAPTURE, m.CaptureRequest(), m.Frame
        )
        named = set(m.OBJECT_NAMES) | {o.name for o in desc.objects}
        named |= set(desc.distractors)
        ctx = {
            "q0": [float(v) for v in frame.arm_q],
            "joints": [j.name for j in desc.joints],
            "lower": [j.lower for j in desc.joints],
            "upper": [j.upper for j in desc.joints],
            "vmax": [j.max_velocity for j in desc.joints],
            "control_dt": desc.control_dt,
            "grippers": [g.name for g in desc.grippers],
            "named_objects": named,
            "owner": self.owner,
            "frame": frame,
            "bad_checkpoints": bad_checkpoints(_weights_dir()),
        }
        ctx["models"] = self.angle_models()
        ctx["state"] = self.robot_state()
        return ctx

    def angle_models(self) -> dict[str, str]:
        """The model serving each input, read by a valid estimate on a frame of the sim."""
        out = {}
        for kind in m.INPUTS:
            req = m.AngleRequest(image=self.ctx_frame.image, box=[80, 80, 140, 140], input=kind)
            out[kind] = call_retry(self.session, keys.ANGLE_ESTIMATE, req, m.AngleReply).model
        return out

    def robot_state(self) -> m.RobotState:
        box: list[m.RobotState] = []
        sub = self.session.declare_subscriber(
            keys.SIM_STATE, lambda s: box.append(m.decode(s.payload.to_bytes(), m.RobotState))
        )
        try:
            deadline = time.monotonic() + 10
            while not box and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            sub.undeclare()
        assert box, "no RobotState on grasp/sim/v3/state within 10 s"
        return box[-1]

    def arm_q(self) -> list[float]:
        return call_retry(self.session, keys.SIM_CAPTURE, m.CaptureRequest(), m.Frame).arm_q

    def health(self, svc: str) -> m.HealthReply:
        return call(self.session, keys.key(svc, "health"), None, m.HealthReply, timeout=5)

    def wait_idle(self, svc: str, timeout: float = 60.0) -> None:
        """After a timeout: wait until the service has no query in flight (or give up)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                if self.health(svc).in_flight == 0:
                    return
            except BusError:
                pass
            time.sleep(0.2)

    def close(self) -> None:
        self._token.undeclare()
        self.session.close()
        for name in ("planner", "angle", "detector", "sim"):
            if name in self.procs:
                self.procs[name].stop()
        self.router.stop()

    # --- one case -----------------------------------------------------------------------

    def check(self, svc: str, res: str, kind: str, payload: bytes, key: str | None = None) -> None:
        """Send one invalid payload; tally and record what happened."""
        key = key or keys.key(svc, res)
        label = f"{svc}/{res}"
        SUMMARY["cases"] += 1
        SUMMARY["by_resource"][label] += 1
        KINDS[kind.split(":")[0]] += 1
        failure = ""
        t0 = time.monotonic()
        try:
            # msgspec.Raw accepts any reply, so a success can never be mistaken for an error
            call(self.session, key, None, msgspec.Raw, CALL_TIMEOUT, payload=payload, retry=False)
            SUMMARY["silent_successes"] += 1
            failure = "silent success"
        except BusError as err:
            SUMMARY["codes"][str(err.code)] += 1
            if err.code in SERVICE_CODES:
                pass
            elif err.code in (ErrorCode.TIMEOUT, ErrorCode.NO_REPLY):
                if self.procs[svc].alive():
                    SUMMARY["timeouts"] += 1
                    failure = f"{err.code} after {time.monotonic() - t0:.1f} s: {err.message}"
                    self.wait_idle(svc)
                else:
                    SUMMARY["crashes"] += 1
                    failure = f"process died ({err.code}): {err.message}"
            else:
                SUMMARY["crashes"] += 1
                failure = f"{err.code}: {err.message}"
        if not failure:
            try:
                self.health(svc)
            except BusError as err:
                SUMMARY["crashes"] += 1
                failure = f"stopped serving: health -> {err.code}: {err.message}"
        if not failure and not self.procs[svc].alive():
            SUMMARY["crashes"] += 1
            failure = "process died"
        if failure:
            FAILURES[label].append(f"[{kind}] {key} {_preview(payload)} -> {failure[:400]}")

    def raw_oversized(self, svc: str, res: str, size: int) -> None:
        """A payload over the limit sent with session.get (past the client's own check)."""
        label = f"{svc}/{res}"
        SUMMARY["cases"] += 1
        SUMMARY["by_resource"][label] += 1
        replies = list(
            self.session.get(keys.key(svc, res), payload=b"\x00" * size, timeout=CALL_TIMEOUT)
        )
        code, failure = "", ""
        if not replies:
            failure = "zero replies"
            SUMMARY["timeouts"] += 1
        elif replies[0].ok is not None:
            failure = "silent success"
            SUMMARY["silent_successes"] += 1
        else:
            try:
                code = m.decode(replies[0].err.payload.to_bytes(), m.ErrorReply).code
            except BusError:
                code = "undecodable"
            SUMMARY["codes"][code] += 1
            if code != ErrorCode.PAYLOAD_TOO_LARGE:
                failure = f"code {code}, expected payload_too_large"
                SUMMARY["crashes" if code == ErrorCode.INTERNAL else "wrong_codes"] += 1
        if failure:
            FAILURES[label].append(f"[raw_oversized] {size} B -> {failure}")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = PropStack(tmp_path_factory.mktemp("props"))
    try:
        yield s
    finally:
        s.close()
        summary = {
            **SUMMARY,
            "by_resource": dict(SUMMARY["by_resource"]),
            "codes": dict(SUMMARY["codes"]),
        }
        print("\nproperty summary:", json.dumps(summary, sort_keys=False))
        print("property kinds:", json.dumps(dict(sorted(KINDS.items()))))


# --- strategies: building blocks --------------------------------------------------------

enc = msgspec.msgpack.encode
NONFINITE = [math.nan, math.inf, -math.inf]
INT64 = st.integers(-(2**63), 2**64 - 1)  # what msgpack encodes
SCALARS = (
    st.none()
    | st.booleans()
    | INT64
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12)
    | st.binary(max_size=12)
)
ANY = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=6,
)
KEY_TEXT = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-.", min_size=1, max_size=12)
_probes: dict[object, msgspec.msgpack.Decoder] = {}


def fits(ftype: object, raw: bytes) -> bool:
    """Whether the msgpack value ``raw`` decodes as ``ftype`` (the field's type alone)."""
    dec = _probes.get(ftype)
    if dec is None:
        dec = _probes[ftype] = msgspec.msgpack.Decoder(msgspec.defstruct("Probe", [("x", ftype)]))
    try:
        dec.decode(b"\x81\xa1x" + raw)
        return True
    except (msgspec.DecodeError, msgspec.ValidationError):
        return False


def locally_invalid(typ: type, payload: bytes) -> bool:
    """Whether grasp_bus.messages.decode refuses the payload as ``typ``."""
    try:
        m.decode(payload, typ)
    except BusError:
        return True
    return False


def get_at(d, path):
    for p in path:
        d = d[p]
    return d


def set_at(d, path, value):
    d = copy.deepcopy(d)
    get_at(d, path[:-1])[path[-1]] = value
    return d


def del_at(d, path):
    d = copy.deepcopy(d)
    del get_at(d, path[:-1])[path[-1]]
    return d


def struct_paths(typ: type, path: tuple = ()) -> list[tuple[tuple, type]]:
    """The request struct and the structs nested in it (the image of a DetectRequest)."""
    out = [(path, typ)]
    for f in msgspec.structs.fields(typ):
        if isinstance(f.type, type) and issubclass(f.type, msgspec.Struct):
            out += struct_paths(f.type, (*path, f.encode_name))
    return out


def float_paths(info: mi.Type, value, path: tuple = ()) -> list[tuple]:
    """Paths of every float in ``value`` (a base request dict), guided by its type."""
    if isinstance(info, mi.FloatType) and isinstance(value, (int, float)):
        return [path]
    if isinstance(info, mi.StructType) and isinstance(value, dict):
        out = []
        for f in info.fields:
            if f.encode_name in value:
                out += float_paths(f.type, value[f.encode_name], (*path, f.encode_name))
        return out
    if isinstance(info, mi.ListType) and isinstance(value, list):
        return [p for i, v in enumerate(value) for p in float_paths(info.item_type, v, (*path, i))]
    if isinstance(info, mi.DictType) and isinstance(value, dict):
        return [p for k, v in value.items() for p in float_paths(info.value_type, v, (*path, k))]
    if isinstance(info, mi.UnionType):
        return [
            p
            for t in info.types
            if not isinstance(t, mi.NoneType)
            for p in float_paths(t, value, path)
        ]
    return []


def first_float_per_field(typ: type, base: dict) -> list[tuple]:
    """One float path per float field (the first element of a list of floats)."""
    seen, out = set(), []
    for p in float_paths(mi.type_info(typ), base):
        field = tuple(x for x in p if isinstance(x, str))
        if field not in seen:
            seen.add(field)
            out.append(p)
    return out


def generic(typ: type, base: st.SearchStrategy, limit: int) -> list[st.SearchStrategy]:
    """Corruptions that need nothing but the request type: each is invalid by construction."""
    structs = struct_paths(typ)
    names = {p: {f.encode_name for f in msgspec.structs.fields(t)} for p, t in structs}

    @st.composite
    def extra_field(draw):
        d = draw(base)
        path, _ = draw(st.sampled_from(structs))
        k = draw(st.text(max_size=10).filter(lambda k: k not in names[path]) | INT64)
        sub = copy.deepcopy(d)
        get_at(sub, path)[k] = draw(ANY)
        return ("extra_field", enc(sub))

    @st.composite
    def wrong_type(draw):
        d = draw(base)
        path, t = draw(st.sampled_from([(p, t) for p, t in structs if names[p]]))
        f = draw(st.sampled_from(msgspec.structs.fields(t)))
        v = draw(ANY.filter(lambda v: not fits(f.type, enc(v))))
        return (f"wrong_type:{f.encode_name}", enc(set_at(d, (*path, f.encode_name), v)))

    @st.composite
    def missing(draw):
        d = draw(base)
        req = [
            (p, f.encode_name) for p, t in structs for f in msgspec.structs.fields(t) if f.required
        ]
        path, name = draw(st.sampled_from(req))
        return (f"missing:{name}", enc(del_at(d, (*path, name))))

    @st.composite
    def nonfinite(draw):
        d = draw(base)
        paths = float_paths(mi.type_info(typ), d)
        if not paths:  # this base has no float: put one in an unknown field instead
            return ("nonfinite_extra", enc({**d, "zz_nan": draw(st.sampled_from(NONFINITE))}))
        p = draw(st.sampled_from(paths))
        return (f"nonfinite:{p[0]}", enc(set_at(d, p, draw(st.sampled_from(NONFINITE)))))

    @st.composite
    def deep(draw):
        d = draw(base)
        raw = b"\x91" * draw(st.integers(1, 20_000)) + b"\xc0"
        fields = [f for f in msgspec.structs.fields(typ) if not fits(f.type, raw)]
        k = draw(st.sampled_from([f.encode_name for f in fields] + ["zz_deep"]))
        return ("deep_nesting", enc({**d, k: msgspec.Raw(raw)}))

    @st.composite
    def trailing(draw):
        return ("trailing_bytes", enc(draw(base)) + draw(st.binary(min_size=1, max_size=16)))

    @st.composite
    def truncated(draw):
        full = enc(draw(base))
        if len(full) < 2:
            return ("truncated", full[:0] + b"\x81")  # a map header with no entry
        return ("truncated", full[: draw(st.integers(1, len(full) - 1))])

    @st.composite
    def oversized(draw):
        d = draw(base)
        n = draw(st.integers(limit + 1, 3 * limit))
        return ("oversized_client", enc({**d, "zz_pad": b"\x00" * n}))

    not_a_map = ANY.filter(lambda v: not isinstance(v, dict)).map(lambda v: ("not_a_map", enc(v)))
    random_dict = st.dictionaries(
        st.sampled_from(sorted(set().union(*names.values())) or ["x"]) | st.text(max_size=8),
        ANY,
        max_size=5,
    ).map(lambda d: ("random_dict", enc(d)))
    arbitrary = st.binary(max_size=512).map(lambda b: ("arbitrary_bytes", b))
    out = [extra_field(), not_a_map, deep(), trailing(), truncated(), oversized()]
    if any(names.values()):
        out += [wrong_type(), nonfinite()]
    if any(f.required for _, t in structs for f in msgspec.structs.fields(t)):
        out.append(missing())
    guarded = [s.filter(lambda c: locally_invalid(typ, c[1])) for s in out]
    return guarded + [
        random_dict.filter(lambda c: locally_invalid(typ, c[1])),
        arbitrary.filter(lambda c: locally_invalid(typ, c[1])),
    ]


def dicts(kind: str, strategy: st.SearchStrategy) -> st.SearchStrategy:
    return strategy.map(lambda d: (kind, enc(d)))


def not_in(values) -> st.SearchStrategy:
    values = set(values)
    return st.text(max_size=16).filter(lambda s: s not in values)


def well_formed_owner(k: str) -> bool:
    parts = k.split("/")
    return len(parts) == 5 and parts[0] == "grasp" and parts[3] == "alive" and "*" not in k


MALFORMED_OWNER = st.one_of(
    st.text(max_size=40).filter(lambda k: not well_formed_owner(k)),
    st.sampled_from(
        [
            "grasp/sim/v3/alive/*",
            "grasp/sim/v3/alive",
            "grasp/sim/v3/alive/a/b",
            "grasp/sim/v3/dead/x",
            "grasps/sim/v2/alive/x",
            "grasp/sim/v3/alive/**",
        ]
    ),
)


def outside(lo: float, hi: float) -> st.SearchStrategy:
    """Finite floats outside [lo, hi] (-0.0 is not below 0.0: the filter says so)."""
    finite = {"allow_nan": False, "allow_infinity": False}
    return (st.floats(max_value=lo, **finite) | st.floats(min_value=hi, **finite)).filter(
        lambda v: not lo <= v <= hi
    )


def int_outside(lo: int, hi: int) -> st.SearchStrategy:
    return st.integers(-(2**63), lo - 1) | st.integers(hi + 1, 2**64 - 1)


def lease_corruptions(base: st.SearchStrategy, ctx: dict) -> list[st.SearchStrategy]:
    """Motions whose lease is broken: refused before anything moves."""

    def with_(field, value_strategy):
        return st.tuples(base, value_strategy).map(lambda t: {**t[0], field: t[1]})

    many = st.integers(m.MAX_OWNERS + 1, 8).map(lambda n: [ctx["owner"]] * n)
    mixed = st.tuples(st.lists(st.just(ctx["owner"]), max_size=2), MALFORMED_OWNER).map(
        lambda t: [*t[0], t[1]]
    )
    ghost = st.text(alphabet="0123456789abcdef", min_size=4, max_size=12).map(
        lambda s: [keys.alive("operator", f"ghost-{s}")]
    )
    return [
        dicts("owner_empty", with_("owner", st.just([]))),
        dicts("owner_too_many", with_("owner", many)),
        dicts("owner_malformed", with_("owner", mixed)),
        dicts("owner_not_alive", with_("owner", ghost)),
        dicts("motion_id_bad", with_("motion_id", st.just("") | st.text(min_size=65, max_size=80))),
        dicts("heartbeat_timeout_range", with_("heartbeat_timeout", outside(0.2, 5.0))),
    ]


# --- strategies: per resource -----------------------------------------------------------


def jpeg(arr: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", arr)
    assert ok
    return buf.tobytes()


def patch_sof(data: bytes, w: int, h: int) -> bytes:
    """The JPEG with the frame size in its SOF0 header replaced (the pixels stay as they are)."""
    b, i = bytearray(data), 2
    while i < len(b) - 4:
        marker, length = b[i + 1], int.from_bytes(b[i + 2 : i + 4], "big")
        if marker == 0xC0:
            b[i + 5 : i + 7] = h.to_bytes(2, "big")
            b[i + 7 : i + 9] = w.to_bytes(2, "big")
            return bytes(b)
        i += 2 + length
    raise AssertionError("no SOF0 marker")


JPEG224 = jpeg(np.full((224, 224, 3), 120, np.uint8))
JPEG50 = jpeg(np.full((50, 50, 3), 120, np.uint8))
# header sizes a JPEG decoder handles quickly: at most 4096x4096 pixels, or over OpenCV's
# 2**30-pixel cap (refused before decoding); the slow band between is one explicit example
SOF_SIDE = st.sampled_from([1, 7, 49, 51, 223, 225, 1000, 4096, 32769, 40000, 65535])
SOF_SIZE = st.tuples(SOF_SIDE, SOF_SIDE).filter(
    lambda s: s[0] * s[1] <= 4096**2 or s[0] * s[1] > 2**30
)
BOMB = (30000, 30000)  # 2.7 GB of pixels from a 1.5 KB request
OVER_CAP = (40000, 30000)  # over OpenCV's 2**30-pixel cap, under libjpeg's 65500 a side


def image_dict(w: int, h: int, encoding: str, data: bytes, stamp: float = 0.0) -> dict:
    return {"width": w, "height": h, "encoding": encoding, "data": data, "stamp": stamp}


def rgb_image(w: int, h: int, fill: int = 100) -> dict:
    return image_dict(w, h, "rgb8", bytes([fill]) * (w * h * 3))


def image_corruptions(ctx_size: tuple[int, int], base: st.SearchStrategy, field="image"):
    """Image corruptions shared by detect and estimate (``ctx_size``: the jpeg header size)."""
    w0, h0 = ctx_size

    def img(strategy):
        return st.tuples(base, strategy).map(lambda t: {**t[0], field: t[1]})

    side = st.integers(-(2**63), 0) | st.integers(m.MAX_IMAGE_SIDE + 1, 2**64 - 1)
    return [
        dicts(
            "image_side_out_of_range",
            img(
                st.tuples(side, st.integers(1, 300), st.binary(max_size=64), st.booleans()).map(
                    lambda t: image_dict(*((t[0], t[1]) if t[3] else (t[1], t[0])), "rgb8", t[2])
                )
            ),
        ),
        dicts(
            "image_encoding_unknown",
            img(not_in(m.ENCODINGS).map(lambda e: image_dict(w0, h0, e, b"\x00" * (w0 * h0 * 3)))),
        ),
        dicts(
            "jpeg_no_soi",
            img(
                st.binary(max_size=256)
                .filter(lambda b: not b.startswith(b"\xff\xd8"))
                .map(lambda b: image_dict(w0, h0, "jpeg", b))
            ),
        ),
        dicts(
            "jpeg_garbage",
            img(st.binary(max_size=256).map(lambda b: image_dict(w0, h0, "jpeg", b"\xff\xd8" + b))),
        ),
    ]


def camera_corruptions(base: st.SearchStrategy) -> list[st.SearchStrategy]:
    """Cameras that cannot have taken a 224x224 frame of the table (check_camera_for)."""

    def cam(strategy):
        return st.tuples(base, strategy).map(
            lambda t: {**t[0], "camera": {**t[0]["camera"], **t[1]}}
        )

    finite = {"allow_nan": False, "allow_infinity": False}
    below_or_above = st.floats(max_value=0.0, **finite) | st.floats(
        min_value=MAX_CAMERA_HEIGHT, exclude_min=True, **finite
    )
    coords = st.floats(-1e6, 1e6)
    return [
        dicts(
            "camera_size_mismatch",
            cam(
                st.tuples(st.integers(1, 4096), st.integers(1, 4096))
                .filter(lambda s: s != (224, 224))
                .map(lambda s: {"width": s[0], "height": s[1]})
            ),
        ),
        dicts(
            "camera_focal_not_positive",
            cam(
                st.tuples(st.floats(-1e6, 0.0), st.booleans()).map(
                    lambda t: {"fx": t[0]} if t[1] else {"fy": t[0]}
                )
            ),
        ),
        dicts(
            "camera_height_range",
            cam(below_or_above.map(lambda z: {"position": [0.1, 0.0, z]})),
        ),
        dicts(
            "camera_position_length",
            cam(
                st.lists(coords, max_size=6)
                .filter(lambda v: len(v) != 3)
                .map(lambda v: {"position": v})
            ),
        ),
        dicts(
            "camera_rotation_length",
            cam(
                st.lists(coords, max_size=12)
                .filter(lambda v: len(v) != 9)
                .map(lambda v: {"rotation": v})
            ),
        ),
    ]


def detect_cases(ctx: dict) -> tuple[list, list]:
    typ = m.DetectRequest
    camera = msgspec.to_builtins(ctx["frame"].camera)
    base = st.builds(
        lambda stamp, seq, extra: {
            "image": {**rgb_image(224, 224), "stamp": stamp},
            "seq": seq,
            **extra,
        },
        st.floats(0, 2e9),
        st.integers(0, 2**31),
        st.fixed_dictionaries(
            {}, optional={"camera": st.just(camera), "min_score": st.floats(0.0, 1.0)}
        ),
    )
    with_camera = base.map(lambda d: {**d, "camera": camera})
    not224 = st.tuples(st.integers(1, 300), st.integers(1, 300)).filter(lambda s: s != (224, 224))

    def img(strategy):
        return st.tuples(base, strategy).map(lambda t: {**t[0], "image": t[1]})

    specific = [
        dicts("rgb8_wrong_size", img(not224.map(lambda s: rgb_image(*s)))),
        dicts(
            "rgb8_wrong_byte_count",
            img(
                st.integers(0, 200_000)
                .filter(lambda n: n != 224 * 224 * 3)
                .map(lambda n: image_dict(224, 224, "rgb8", b"\x07" * n))
            ),
        ),
        dicts(
            "mono8_refused",
            img(
                st.tuples(st.integers(1, 300), st.integers(1, 300)).map(
                    lambda s: image_dict(s[0], s[1], "mono8", b"\x80" * (s[0] * s[1]))
                )
            ),
        ),
        dicts(
            "jpeg_decodes_wrong_size",
            img(
                st.tuples(not224, st.integers(1, 4096), st.integers(1, 4096)).map(
                    lambda t: image_dict(
                        t[1], t[2], "jpeg", jpeg(np.full((t[0][1], t[0][0], 3), 60, np.uint8))
                    )
                )
            ),
        ),
        dicts(
            "jpeg_header_size",
            img(
                SOF_SIZE.filter(lambda s: s != (224, 224)).map(
                    lambda s: image_dict(224, 224, "jpeg", patch_sof(JPEG224, *s))
                )
            ),
        ),
        dicts(
            "min_score_range",
            st.tuples(base, outside(0.0, 1.0)).map(lambda t: {**t[0], "min_score": t[1]}),
        ),
        *camera_corruptions(with_camera),
        *image_corruptions((224, 224), base),
    ]
    explicit = [
        (kind, enc({"image": image_dict(224, 224, "jpeg", patch_sof(JPEG224, *size))}))
        for kind, size in (("jpeg_over_pixel_cap", OVER_CAP), ("jpeg_bomb", BOMB))
    ] + [
        ("nonfinite:camera", enc({"image": rgb_image(224, 224), "camera": {**camera, k: v}}))
        for k in ("fx", "cy")
        for v in NONFINITE
    ]
    return generic(typ, base, limits.request_limit("detector", "detect")) + specific, explicit


def estimate_cases(ctx: dict) -> tuple[list, list]:
    """AngleRequest v3: the frame and the detector's box; the service cuts the crop."""
    typ = m.AngleRequest
    frame = msgspec.to_builtins(ctx["frame"].image)
    w, h = frame["width"], frame["height"]
    box = st.tuples(
        st.floats(0, w - 30), st.floats(0, h - 30), st.floats(20, 60), st.floats(20, 60)
    ).map(lambda t: [t[0], t[1], min(w, t[0] + t[2]), min(h, t[1] + t[3])])
    base = st.fixed_dictionaries(
        {"image": st.just(frame), "box": box},
        optional={"input": st.sampled_from(m.INPUTS), "want_crop": st.booleans()},
    )

    def with_(field, strategy):
        return st.tuples(base, strategy).map(lambda t: {**t[0], field: t[1]})

    coord = st.floats(-1e4, 1e4)
    degenerate = st.tuples(coord, coord, coord, coord).filter(
        lambda b: not (b[0] < b[2] and b[1] < b[3])
    )
    outside_image = st.tuples(st.floats(1, 100), st.floats(1, 100), st.integers(0, 3)).map(
        lambda t: [
            [-t[0] - t[1], 10.0, -t[0], 50.0],  # left of the image
            [10.0, -t[0] - t[1], 50.0, -t[0]],  # above it
            [w + t[0], 10.0, w + t[0] + t[1], 50.0],  # right of it
            [10.0, h + t[0], 50.0, h + t[0] + t[1]],  # below it
        ][t[2]]
    )
    specific = [
        dicts("input_unknown", with_("input", not_in(m.INPUTS))),
        dicts(
            "box_wrong_length",
            with_("box", st.lists(st.floats(0, 200), max_size=8).filter(lambda b: len(b) != 4)),
        ),
        dicts("box_degenerate", with_("box", degenerate.map(list))),
        dicts("box_outside_image", with_("box", outside_image)),
        dicts(
            "rgb8_wrong_byte_count",
            with_(
                "image",
                st.integers(0, 200_000)
                .filter(lambda n: n != w * h * 3)
                .map(lambda n: image_dict(w, h, "rgb8", b"\x07" * n)),
            ),
        ),
        dicts(
            "jpeg_header_size",
            with_(
                "image",
                SOF_SIZE.filter(lambda s: s != (w, h)).map(
                    lambda s: image_dict(w, h, "jpeg", patch_sof(JPEG224, *s))
                ),
            ),
        ),
        *image_corruptions((224, 224), base),
    ]
    good = {"image": frame, "box": [80.0, 80.0, 140.0, 140.0]}
    explicit = [
        (kind, enc({**good, "image": image_dict(224, 224, "jpeg", patch_sof(JPEG224, *size))}))
        for kind, size in (("jpeg_over_pixel_cap", OVER_CAP), ("jpeg_bomb", BOMB))
    ] + [("nonfinite:box", enc({**good, "box": [80.0, v, 140.0, 140.0]})) for v in NONFINITE]
    return generic(typ, base, limits.request_limit("angle", "estimate")) + specific, explicit


def reload_cases(ctx: dict) -> tuple[list, list]:
    """ReloadRequest v3: the checkpoint's bytes travel in the request."""
    typ = m.ReloadRequest
    bad = st.sampled_from(ctx["bad_checkpoints"]).map(lambda t: {"checkpoint": t[1], "input": t[2]})
    inputs = st.sampled_from(m.INPUTS)
    specific = [
        dicts("bad_checkpoint", bad),
        dicts("checkpoint_empty", inputs.map(lambda i: {"checkpoint": b"", "input": i})),
        dicts(
            "checkpoint_over_limit",
            st.integers(1, 8192).map(lambda n: {"checkpoint": b"\x00" * (m.MAX_CHECKPOINT + n)}),
        ),
        dicts(
            "input_unknown",
            st.tuples(bad, not_in(m.INPUTS)).map(lambda t: {**t[0], "input": t[1]}),
        ),
    ]
    explicit = [
        (f"bad_checkpoint:{k}", enc({"checkpoint": b, "input": i}))
        for k, b, i in ctx["bad_checkpoints"]
    ]
    return generic(typ, bad, limits.request_limit("angle", "reload")) + specific, explicit


def weights_cases(ctx: dict) -> tuple[list, list]:
    typ = m.WeightsRequest
    base = st.sampled_from([{}, *({"input": i} for i in m.INPUTS)])
    specific = [dicts("input_unknown", not_in(m.INPUTS).map(lambda i: {"input": i}))]
    return generic(typ, base, limits.request_limit("angle", "weights")) + specific, []


def audit_cases(svc: str):
    def cases(ctx: dict) -> tuple[list, list]:
        base = st.sampled_from([{}, {"since": 0.0}, {"limit": 10}, {"since": 1e9, "limit": 1}])
        bad_limit = st.one_of(st.integers(max_value=0), st.integers(min_value=m.MAX_AUDIT + 1))
        specific = [
            dicts("limit_out_of_range", bad_limit.map(lambda n: {"limit": n})),
            dicts("since_not_finite", st.sampled_from([math.inf, -math.inf]).map(
                lambda t: {"since": t})),
        ]  # fmt: skip
        return generic(m.AuditRequest, base, limits.request_limit(svc, "audit")) + specific, []

    return cases


def grasp_cases(ctx: dict) -> tuple[list, list]:
    typ = m.GraspRequest
    base = st.fixed_dictionaries(
        {"object": st.sampled_from(m.OBJECT_NAMES)},
        optional={
            "gripper": st.sampled_from([None, "two", "three"]),
            "place_back": st.booleans(),
            "refine": st.booleans(),
            "hold_s": st.floats(0, 30),
        },
    )

    def with_(field, strategy):
        return st.tuples(base, strategy).map(lambda t: {**t[0], field: t[1]})

    specific = [
        dicts("object_unknown", with_("object", not_in(m.OBJECT_NAMES))),
        dicts("gripper_unknown", with_("gripper", not_in(["two", "three"]))),
        dicts("hold_s_range", with_("hold_s", outside(0.0, 30.0))),
        dicts("owner_malformed", with_("owner", MALFORMED_OWNER.filter(bool))),
    ]
    explicit = [("nonfinite:hold_s", enc({"object": "cylinder", "hold_s": v})) for v in NONFINITE]
    return generic(typ, base, limits.request_limit("planner", "grasp")) + specific, explicit


def reset_cases(ctx: dict) -> tuple[list, list]:
    typ = m.ResetRequest
    known = sorted(ctx["named_objects"])
    base = st.fixed_dictionaries(
        {"seed": st.integers(0, 2**31)},
        optional={
            "gripper": st.sampled_from([None, *ctx["grippers"]]),
            "objects": st.none() | st.lists(st.sampled_from(m.OBJECT_NAMES), unique=True),
            "distractors": st.integers(0, 8),
            "poses": st.just({"cylinder": [0.1, 0.05, 0.3]}),
        },
    )
    pose = st.lists(st.floats(-1, 1), min_size=3, max_size=3)

    def with_(field, strategy):
        return st.tuples(base, strategy).map(lambda t: {**t[0], field: t[1]})

    def absent_pose(t):
        objects, name, p = t
        return {"seed": 7, "objects": objects, "poses": {name: p}}

    subsets = st.lists(st.sampled_from(m.OBJECT_NAMES), unique=True, max_size=2)
    specific = [
        dicts("seed_range", with_("seed", int_outside(0, 2**63 - 1))),
        dicts("distractors_range", with_("distractors", int_outside(0, 8))),
        dicts("gripper_unknown", with_("gripper", not_in(ctx["grippers"]))),
        dicts(
            "objects_unknown",
            with_(
                "objects",
                st.tuples(st.lists(st.sampled_from(m.OBJECT_NAMES)), not_in(known)).map(
                    lambda t: [*t[0], t[1]]
                ),
            ),
        ),
        dicts(
            "pose_unknown_object",
            st.tuples(not_in(known), pose).map(lambda t: {"seed": 3, "poses": {t[0]: t[1]}}),
        ),
        dicts(
            "pose_object_not_in_scene",
            st.tuples(subsets, st.sampled_from(m.OBJECT_NAMES), pose)
            .filter(lambda t: t[1] not in t[0])
            .map(absent_pose),
        ),
        dicts(
            "pose_wrong_length",
            st.tuples(st.sampled_from(m.OBJECT_NAMES), st.lists(st.floats(-1, 1), max_size=8))
            .filter(lambda t: len(t[1]) != 3)
            .map(lambda t: {"seed": 5, "poses": {t[0]: t[1]}}),
        ),
    ]
    explicit = [
        ("nonfinite:poses", enc({"seed": 1, "poses": {"cylinder": [0.1, 0.05, v]}}))
        for v in NONFINITE
    ]
    return generic(typ, base, limits.request_limit("sim", "reset")) + specific, explicit


def capture_cases(ctx: dict) -> tuple[list, list]:
    typ = m.CaptureRequest
    base = st.sampled_from([{}, {"encoding": "rgb8"}, {"encoding": "jpeg"}])
    specific = [dicts("encoding_unknown", not_in(["rgb8", "jpeg"]).map(lambda e: {"encoding": e}))]
    return generic(typ, base, limits.request_limit("sim", "capture")) + specific, []


def empty_cases(typ: type, svc: str, res: str):
    return lambda ctx: (generic(typ, st.just({}), limits.request_limit(svc, res)), [])


def execute_cases(ctx: dict) -> tuple[list, list]:
    typ = m.ExecuteRequest
    q0, lo, hi, vmax = (np.array(ctx[k]) for k in ("q0", "lower", "upper", "vmax"))
    q0l = [float(v) for v in q0]  # msgpack encodes Python floats, not numpy ones
    joints = ctx["joints"]
    base = st.builds(
        lambda n, dt, hb, mid: {
            "points": [list(q0l)] * n,
            "dt": dt,
            "joints": list(joints),
            "owner": [ctx["owner"]],
            "motion_id": mid,
            "heartbeat_timeout": hb,
        },
        st.integers(2, 5),
        st.sampled_from([ctx["control_dt"], 0.01, 0.05]),
        st.floats(0.2, 5.0),
        st.text(alphabet="abcdef0123456789", min_size=1, max_size=64),
    )

    def with_(field, strategy):
        return st.tuples(base, strategy).map(lambda t: {**t[0], field: t[1]})

    def ragged(t):
        d, i, n = t
        pts = [list(p) for p in d["points"]]
        pts[i % len(pts)] = (q0l * 2)[:n]
        return {**d, "points": pts}

    def beyond(t):
        d, j, side, delta, at = t
        p = list(q0l)
        p[j] = float(hi[j] + delta) if side else float(lo[j] - delta)
        pts = [list(q) for q in d["points"]]
        pts[at % len(pts)] = p
        return {**d, "points": pts}

    def jump(t):  # the first point far from where the arm is, within limits
        d, j, f = t
        far = hi[j] if hi[j] - q0[j] > q0[j] - lo[j] else lo[j]
        p = list(q0l)
        p[j] = float(q0[j] + f * (far - q0[j]))
        return {**d, "points": [p, p]}

    def too_fast(t):  # a step faster than the joint allows, within limits
        d, j, f = t
        far = hi[j] if hi[j] - q0[j] > q0[j] - lo[j] else lo[j]
        step = vmax[j] * d["dt"] * 1.5 + f * (abs(far - q0[j]) - vmax[j] * d["dt"] * 1.5)
        p = list(q0l)
        p[j] = float(q0[j] + np.sign(far - q0[j]) * step)
        return {**d, "points": [list(q0l), p]}

    def fits_jump(t):
        d, j, f = t
        far = hi[j] if hi[j] - q0[j] > q0[j] - lo[j] else lo[j]
        return abs(f * (far - q0[j])) > 1.5 * (vmax[j] * d["dt"] * 1.1 + 0.01)

    def fits_fast(t):
        d, j, _ = t
        far = hi[j] if hi[j] - q0[j] > q0[j] - lo[j] else lo[j]
        return abs(far - q0[j]) > vmax[j] * d["dt"] * 1.5

    def other_joints(t):
        d, names = t
        n = len(names)
        return {**d, "joints": names, "points": [(q0l * 2)[:n]] * 2}

    jidx = st.integers(0, len(joints) - 1)
    names = st.permutations(joints).filter(lambda p: list(p) != list(joints)).map(list) | st.lists(
        st.text(max_size=10), min_size=1, max_size=6
    ).filter(lambda p: p != list(joints))
    specific = [
        dicts("points_empty", with_("points", st.just([]))),
        dicts(
            "points_ragged",
            st.tuples(base, st.integers(0, 4), st.integers(0, 8).filter(lambda n: n != 4)).map(
                ragged
            ),
        ),
        dicts("dt_range", with_("dt", outside(1e-4, 1.0))),
        dicts("joints_wrong", st.tuples(base, names).map(other_joints)),
        dicts(
            "point_out_of_limits",
            st.tuples(base, jidx, st.booleans(), st.floats(1e-3, 1e3), st.integers(0, 4)).map(
                beyond
            ),
        ),
        dicts(
            "start_not_current",
            st.tuples(base, jidx, st.floats(0.3, 1.0)).filter(fits_jump).map(jump),
        ),
        dicts(
            "velocity_over_limit",
            st.tuples(base, jidx, st.floats(0, 1)).filter(fits_fast).map(too_fast),
        ),
        dicts(
            "too_many_points",
            st.tuples(base, st.integers(60_001, 60_010)).map(
                lambda t: {**t[0], "points": [list(q0l)] * t[1]}
            ),
        ),
        *lease_corruptions(base, ctx),
    ]
    b = {
        "points": [list(q0l)] * 2,
        "dt": 0.01,
        "owner": [ctx["owner"]],
        "motion_id": "x",
    }
    explicit = [
        (f"nonfinite:{'/'.join(map(str, p))}", enc(set_at(b, p, v)))
        for p in first_float_per_field(typ, {**b, "heartbeat_timeout": 1.0})
        for v in NONFINITE
    ]
    return generic(typ, base, limits.request_limit("sim", "execute")) + specific, explicit


def gripper_cases(ctx: dict) -> tuple[list, list]:
    typ = m.GripperRequest
    base = st.builds(
        lambda c, hb: {
            "command": c,
            "owner": [ctx["owner"]],
            "motion_id": "prop",
            "heartbeat_timeout": hb,
        },
        st.sampled_from(["open", "close"]),
        st.floats(0.2, 5.0),
    )
    specific = [
        dicts(
            "command_unknown",
            st.tuples(base, not_in(["open", "close"])).map(lambda t: {**t[0], "command": t[1]}),
        ),
        *lease_corruptions(base, ctx),
    ]
    b = {"command": "open", "owner": [ctx["owner"]], "motion_id": "x"}
    explicit = [
        ("nonfinite:heartbeat_timeout", enc({**b, "heartbeat_timeout": v})) for v in NONFINITE
    ]
    return generic(typ, base, limits.request_limit("sim", "gripper")) + specific, explicit


def unknown_cases(svc: str):
    def build(ctx):
        known = set(RESOURCES[svc])
        chunk = KEY_TEXT.filter(lambda c: c not in known)
        resource = st.lists(chunk, min_size=1, max_size=3).map("/".join)
        version = KEY_TEXT.filter(lambda v: v != keys.VERSION)
        payload = st.binary(max_size=64) | st.just(b"")
        return [
            st.tuples(resource, payload).map(
                lambda t: ("unknown_resource", t[1], keys.key(svc, t[0]))
            ),
            st.tuples(version, st.sampled_from(RESOURCES[svc]), payload).map(
                lambda t: ("version_mismatch", t[2], keys.key(svc, t[1], version=t[0]))
            ),
        ], []

    return build


BUILDERS = {
    ("sim", "robot"): empty_cases(m.TruthRequest, "sim", "robot"),
    ("sim", "reset"): reset_cases,
    ("sim", "capture"): capture_cases,
    ("sim", "execute"): execute_cases,
    ("sim", "gripper"): gripper_cases,
    ("sim", "truth"): empty_cases(m.TruthRequest, "sim", "truth"),
    ("sim", "trace"): empty_cases(m.TraceRequest, "sim", "trace"),
    ("sim", "stop"): empty_cases(m.StopRequest, "sim", "stop"),
    ("sim", "state"): empty_cases(m.StateRequest, "sim", "state"),
    ("sim", "audit"): audit_cases("sim"),
    ("detector", "detect"): detect_cases,
    ("detector", "detect-priority"): detect_cases,  # the arm's lane: the same request
    ("angle", "estimate"): estimate_cases,
    ("angle", "reload"): reload_cases,
    ("angle", "weights"): weights_cases,
    ("angle", "audit"): audit_cases("angle"),
    ("planner", "grasp"): grasp_cases,
    **{(svc, "health"): empty_cases(m.HealthRequest, svc, "health") for svc in RESOURCES},
    **{(svc, UNKNOWN): unknown_cases(svc) for svc in RESOURCES},
}


# --- the tests --------------------------------------------------------------------------


def test_the_targets_are_every_resource_of_every_service(stack):
    """Each service names its resources when asked for one it lacks: all must be targets."""
    for svc in RESOURCES:
        with pytest.raises(BusError) as e:
            call(stack.session, keys.key(svc, "zz-none"), None, msgspec.Raw, timeout=CALL_TIMEOUT)
        assert e.value.code == ErrorCode.UNKNOWN_RESOURCE, e.value
        served = re.search(r"\(known: (.*)\)", e.value.message)
        assert served, e.value.message
        assert set(served.group(1).split(", ")) == set(RESOURCES[svc]), (svc, e.value.message)


def test_resource_rejects_invalid_payloads(stack, target):
    svc, res, _typ, n = target
    if n == 0:
        pytest.skip("no cases for this resource at this --cases")
    strategies, explicit = BUILDERS[(svc, res)](stack.ctx)
    explicit = explicit[: n // 2]
    cases = st.one_of(strategies).map(lambda c: c if len(c) == 3 else (*c, None))

    @settings(
        max_examples=max(1, n - len(explicit)),
        deadline=None,
        database=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=[
            HealthCheck.too_slow,
            HealthCheck.filter_too_much,
            HealthCheck.data_too_large,
            HealthCheck.large_base_example,
        ],
    )
    @given(case=cases)
    def prop(case):
        kind, payload, key = case
        stack.check(svc, res, kind, payload, key)

    for kind, payload in explicit:
        prop = example(case=(kind, payload, None))(prop)
    prop()
    if res == "reload":
        assert stack.angle_models() == stack.ctx["models"], "a refused reload changed a model"
    fails = FAILURES.get(f"{svc}/{res}", [])
    assert not fails, f"{len(fails)} failing case(s):\n" + "\n".join(fails[:20])


def _oversized_targets():
    for svc, res, _, _ in TARGETS:
        if res == UNKNOWN:
            continue
        limit = limits.request_limit(svc, res)
        # the router drops a listed resource's payload over limit + FRAMING: stay under it
        listed = (svc, res) in limits.REQUEST
        top = limit + limits.FRAMING // 2 if listed else 2 * limit - 1
        yield pytest.param(svc, res, [limit + 1, (limit + top) // 2, top], id=f"{svc}-{res}")


@pytest.mark.parametrize("svc,res,sizes", list(_oversized_targets()))
def test_service_checks_the_size_itself(stack, svc, res, sizes):
    for size in sizes:
        stack.raw_oversized(svc, res, size)
        stack.health(svc)
    fails = FAILURES.get(f"{svc}/{res}", [])
    assert not [f for f in fails if f.startswith("[raw_oversized]")], fails


def test_every_process_survived_and_the_arm_never_moved(stack):
    for name, proc in {**stack.procs, "router": stack.router}.items():
        assert proc.alive(), f"{name} died:\n{proc.log()}"
    for svc in stack.procs:
        stack.health(svc)
    q = stack.arm_q()
    assert np.allclose(q, stack.ctx["q0"], atol=1e-9), f"the arm moved: {stack.ctx['q0']} -> {q}"
    state = stack.robot_state()
    before = stack.ctx["state"]
    assert abs(state.gripper_opening - before.gripper_opening) < 1e-9, "the gripper moved"
    assert state.gripper == before.gripper and state.held == before.held
    print("\nproperty failures:", json.dumps({k: len(v) for k, v in FAILURES.items()}))
