"""The viewer under load: the real Viser server driven by real websocket sessions that speak Viser's own protocol.

Each client connects as the browser does (subprotocol ``viser-v<version>``, a first camera message registers
it), replays the GUI state the server sends (msgpack, zstd-compressed, see ``viser.infra._infra``), sends
``GuiUpdateMessage`` value changes and reads what comes back. The GUI is shared by every client (one server
state), so each client owns its own inputs and waits, after each change, for the visible effect that only that
change can have:

- ``selector``: the query (dropdown, or the index slider): the status line names the query;
- ``kps_a``: settings A, ``random`` strategy: the diagnosis shows exactly K keypoints in column A;
- ``kps_b``: compare mode, settings B ``random``: exactly K keypoints in column B;
- ``display``: the SfM points / train cameras checkboxes: the scene node's visibility message.

Every client disconnects and reconnects half-way (the replay must show its own inputs as it left them). The
counts are bounded (4 clients x 20 changes); waits have generous timeouts, nothing depends on timing. The
summary line (printed) is what the README quotes.
"""

from __future__ import annotations

import random
import threading
import time
import urllib.request

import msgspec
import numpy as np
import psutil
import pytest
import viser
import websockets.sync.client
import zstandard

from pixviz.rerun_log.serve import free_port
from pixviz.viewer.debugger import ViewerApp
from pixviz.viewer.oracle import OracleLocalizer, make_wall_scene

N_CLIENTS = 4
N_CHANGES = 20
RECONNECT_AFTER = 10
WAIT = 90.0  # seconds any one expected message may take (a generous bound; correctness never depends on it)
KPS_POOL = list(range(20, 1201, 10))  # the wall scene's network has 40 x 30 = 1200 cells: random picks exactly K
MAX_RSS_GROWTH_MB = 250  # both rounds, from a warmed-up server (the engine may keep up to 4096 results)
MAX_MESSAGES_PER_CHANGE = 80  # received by all clients after their replays, per change (measured: 36)
MAX_FRAMES_TO_SEEN = 40  # frames a client reads until its change shows (measured: median 2, at most 11)
MAX_ROUND_GROWTH_MB = 120  # the second round over the first (measured: -10 to +58 MB): nothing piles up per round


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    return make_wall_scene(tmp_path_factory.mktemp("wall"))


@pytest.fixture
def app(wall, tmp_path):
    a = ViewerApp(wall, OracleLocalizer(wall), host="127.0.0.1", port=free_port(), export_dir=tmp_path / "exports")
    try:
        assert a.wait_split(60)
        yield a
    finally:
        a.stop()


def rss_mb() -> float:
    """This process's resident memory (the server runs in it), freed memory handed back to the OS first: the
    32 callback threads' malloc arenas otherwise keep it, and the figure drifts by tens of MB."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the plain figure
        pass
    return psutil.Process().memory_info().rss / 2**20


def http_ok(url: str) -> bool:
    with urllib.request.urlopen(url, timeout=30) as resp:
        return resp.status == 200 and b"<html" in resp.read(4096).lower()


def decode_frame(frame: bytes) -> list[dict]:
    """The messages of one server frame: ``[8: msgpack size][8: zstd size][zstd msgpack][binary buffers]``."""
    n_inner = int.from_bytes(frame[:8], "little")
    n_zstd = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + n_zstd], max_output_size=n_inner)
    return msgspec.msgpack.decode(inner)["messages"]


class ViserClient:
    """One websocket session: the GUI and scene-visibility state as this client has received it."""

    def __init__(self, url: str) -> None:
        self.ws_url = url.replace("http://", "ws://")
        self.sent = self.received = self.frames = 0
        self.after_replay = 0  # messages received once the replay was done (the updates of every change)
        self.ws = None

    def connect(self) -> ViserClient:
        self.gui: dict[str, dict] = {}  # uuid -> props and value
        self.visible: dict[str, bool] = {}  # scene node name -> visibility
        self.replayed = False
        self.ws = websockets.sync.client.connect(self.ws_url, subprotocols=[f"viser-v{viser.__version__}"],
                                                 max_size=None, proxy=None, open_timeout=WAIT)
        # The server counts a client as connected (and runs GUI callbacks for it) after its first camera message.
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, -8.0],
                   "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 720, "image_width": 1280,
                   "look_at": [0.0, 0.0, 6.0], "up_direction": [0.0, -1.0, 0.0]})
        self.wait_for(lambda: self.replayed)
        return self

    def close(self) -> None:
        if self.ws is not None:
            self.ws.close()
            self.ws = None

    def send(self, message: dict) -> float:
        self.ws.send(msgspec.msgpack.encode(message))
        self.sent += 1
        return time.perf_counter()

    def set_value(self, uuid: str, value) -> float:
        """What a browser sends when an input changes (its own copy changes at once); returns when it was sent."""
        self.gui.setdefault(uuid, {})["value"] = value
        return self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    def wait_for(self, condition, what: str = "the replay", timeout: float = WAIT) -> float:
        """Read messages until ``condition()`` holds; returns when it did."""
        deadline = time.monotonic() + timeout
        while not condition():
            left = deadline - time.monotonic()
            try:
                if left <= 0:
                    raise TimeoutError
                self._apply(self.ws.recv(timeout=left))
            except TimeoutError:
                raise AssertionError(f"waited {timeout:.0f} s for {what}") from None
        return time.perf_counter()

    def _apply(self, frame: bytes) -> None:
        self.frames += 1
        for m in decode_frame(frame):
            self.received += 1
            self.after_replay += self.replayed
            kind = m["type"]
            if kind == "ReplayDoneMessage":
                self.replayed = True
            elif kind == "GuiUpdateMessage":
                self.gui.setdefault(m["uuid"], {}).update(m["updates"])
            elif kind == "GuiRemoveMessage":
                self.gui.pop(m["uuid"], None)
            elif kind.startswith("Gui") and "uuid" in m and isinstance(m.get("props"), dict):
                self.gui[m["uuid"]] = {**m["props"], **({"value": m["value"]} if "value" in m else {})}
            elif kind == "SetSceneNodeVisibilityMessage":
                self.visible[m["name"]] = bool(m["visible"])

    def content(self, uuid: str) -> str:
        """A markdown element's text (on the wire: ``_markdown``)."""
        return str(self.gui.get(uuid, {}).get("_markdown", ""))

    def value(self, uuid: str):
        return self.gui.get(uuid, {}).get("value")


def keypoints_shown(diagnosis: str) -> list[int]:
    """The keypoint counts of the diagnosis table's columns (A, and B in compare mode)."""
    for line in diagnosis.splitlines():
        if line.startswith("| keypoints / inliers |"):
            return [int(cell.split("/")[0]) for cell in line.strip().strip("|").split("|")[1:]]
    return []


class Handles:
    """The uuids of the inputs and outputs the clients use (from the server's handles)."""

    def __init__(self, app: ViewerApp) -> None:
        g = app.gui
        self.query, self.index = g.query._impl.uuid, g.index._impl.uuid
        self.status, self.diagnosis = g.status._impl.uuid, g.diagnosis._impl.uuid
        self.strategy_a, self.kps_a = g.controls_a.strategy._impl.uuid, g.controls_a.max_kps._impl.uuid
        self.compare = g.compare._impl.uuid
        self.strategy_b, self.kps_b = g.controls_b.strategy._impl.uuid, g.controls_b.max_kps._impl.uuid
        self.show_points, self.show_train = g.show_points._impl.uuid, g.show_train._impl.uuid
        self.points_node, self.train_node = app.scene3d.points.name, app.scene3d.train_cams.name


def run_client(role: str, url: str, h: Handles, names: list[str], seed: int, out: dict) -> None:
    """``N_CHANGES`` changes of the inputs ``role`` owns, each waited for; a reconnect after ``RECONNECT_AFTER``."""
    rng = random.Random(seed)
    c = ViserClient(url).connect()
    latencies, frames, last = [], [], {}
    try:
        for i in range(N_CHANGES):
            frames_before = c.frames
            if role == "selector":
                current = c.value(h.query)
                name = rng.choice([n for n in names if n != current])
                if i % 2:  # the slider: its position in the dropdown's order
                    sent = c.set_value(h.index, c.gui[h.query]["options"].index(name))
                else:
                    sent = c.set_value(h.query, name)
                got = c.wait_for(lambda name=name: f"query **{name}** (" in c.content(h.status),
                                 f"change {i}: the status line naming {name}")
                last = {"selected": name}
            elif role in ("kps_a", "kps_b"):
                col = 0 if role == "kps_a" else 1
                if i == 0:  # once: the random strategy (exactly K keypoints), and compare mode for B
                    if role == "kps_b":
                        c.set_value(h.compare, True)
                    c.set_value(h.strategy_a if col == 0 else h.strategy_b, "random")
                uuid = h.kps_a if col == 0 else h.kps_b
                k = rng.choice([k for k in KPS_POOL if k != c.value(uuid)])
                sent = c.set_value(uuid, k)
                got = c.wait_for(lambda k=k, col=col: keypoints_shown(c.content(h.diagnosis))[col:col + 1] == [k],
                                 f"change {i}: {k} keypoints in the diagnosis's column {'AB'[col]}")
                last = {"kps": k}
            else:  # display
                node, uuid = (h.points_node, h.show_points) if i % 2 == 0 else (h.train_node, h.show_train)
                on = not c.value(uuid)
                sent = c.set_value(uuid, on)
                got = c.wait_for(lambda node=node, on=on: c.visible.get(node) is on,
                                 f"change {i}: scene node {node} visible={on}")
                last[uuid] = on
            latencies.append(got - sent)
            frames.append(c.frames - frames_before)
            if i + 1 == RECONNECT_AFTER:  # leave, come back: the replay shows this client's inputs as it left them
                c.close()
                c.connect()
                if role == "selector":
                    assert c.value(h.query) == last["selected"]
                    assert f"query **{last['selected']}** (" in c.content(h.status)
                elif role in ("kps_a", "kps_b"):
                    assert c.value(h.kps_a if role == "kps_a" else h.kps_b) == last["kps"]
                else:
                    assert all(c.value(uuid) is on for uuid, on in last.items())
        out.update(client=c, latencies=latencies, frames=frames, last=last)
    except BaseException as e:  # noqa: BLE001 - reported by the test
        out["error"] = f"client {role}: {e!r}"
        c.close()


ROLES = ("selector", "kps_a", "kps_b", "display")[:N_CLIENTS]


def round_of_clients(app: ViewerApp, h: Handles, seed: int) -> tuple[list[dict], float]:
    """``N_CLIENTS`` clients at once, each doing its ``N_CHANGES`` changes; then checks that the last change of
    each client is the server's state and what every client shows; the clients then leave."""
    outs = [{} for _ in ROLES]
    threads = [threading.Thread(target=run_client, args=(r, app.url, h, list(app.names), seed + k, outs[k]))
               for k, r in enumerate(ROLES)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10 * WAIT)
    took = time.perf_counter() - t0
    assert not any(t.is_alive() for t in threads)
    errors = [o["error"] for o in outs if "error" in o]
    assert not errors, errors
    clients = [o["client"] for o in outs]
    try:
        # every client's last change (issued after all its others) is the server's state ...
        last = {r: o["last"] for r, o in zip(ROLES, outs)}
        settings = app.settings
        assert app.selected == last["selector"]["selected"]
        assert settings["A"].select.strategy == "random" and settings["A"].select.max_kps == last["kps_a"]["kps"]
        assert settings["B"].select.strategy == "random" and settings["B"].select.max_kps == last["kps_b"]["kps"]
        ra, rb = app.results["A"], app.results["B"]
        assert ra.name == rb.name == app.selected  # ... computed for the selected query with those settings
        assert (ra.n_keypoints, rb.n_keypoints) == (last["kps_a"]["kps"], last["kps_b"]["kps"])
        toggles = {h.show_points: app.gui.show_points, h.show_train: app.gui.show_train}
        assert all(toggles[uuid].value is on for uuid, on in last["display"].items())
        assert app.scene3d.points.visible is app.gui.show_points.value
        assert app.scene3d.train_cams.visible is app.gui.show_train.value
        # ... and what every client shows in the end (each one saw the others' changes too)
        want = {h.query: app.selected, h.kps_a: ra.n_keypoints, h.kps_b: rb.n_keypoints, h.compare: True,
                h.show_points: app.gui.show_points.value, h.show_train: app.gui.show_train.value}
        for c in clients:
            c.wait_for(lambda c=c: all(c.value(u) == v for u, v in want.items())
                       and keypoints_shown(c.content(h.diagnosis)) == [ra.n_keypoints, rb.n_keypoints]
                       and f"query **{app.selected}** (" in c.content(h.status), "the final state")
    finally:
        for c in clients:
            c.close()
    # they left: the server lets them go
    deadline = time.monotonic() + WAIT
    while app.server.get_clients() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert app.server.get_clients() == {}
    return outs, took


def test_viewer_under_load_with_real_websocket_clients(app, capsys):
    h = Handles(app)
    warm = ViserClient(app.url).connect()  # one session first: the server's buffers and caches warm up
    # the replay holds every element the clients use (they address the server's handles by these uuids)
    assert {h.query, h.index, h.status, h.diagnosis, h.strategy_a, h.kps_a, h.compare, h.strategy_b, h.kps_b,
            h.show_points, h.show_train} <= set(warm.gui)
    warm.close()
    # Viser 1.1.1 keeps the messages a late joiner needs in one buffer, coalesced per GUI element and scene node
    buffer = app.server._websock_server._broadcast_buffer.message_from_id
    rss0 = rss_mb()
    first, took1 = round_of_clients(app, h, seed=0)
    rss1, kept1 = rss_mb(), len(buffer)
    second, took2 = round_of_clients(app, h, seed=100)  # the same again: what a round leaves behind must not grow
    rss2, kept2 = rss_mb(), len(buffer)
    assert kept2 == kept1, (kept1, kept2)  # the replay buffer does not pile up messages
    assert len(app.engine.loc._results) <= app.engine.loc._results.maxsize
    assert app.errors == []
    # the server keeps answering after everyone left: HTTP, and a new session's change is computed
    assert http_ok(app.url)
    late = ViserClient(app.url).connect()
    try:
        other = next(n for n in app.names if n != app.selected)
        late.set_value(h.query, other)
        late.wait_for(lambda: f"query **{other}** (" in late.content(h.status), f"the status line naming {other}")
        assert app.selected == other and app.results["A"].name == other
    finally:
        late.close()
    assert app.errors == []
    total_mb, second_mb = rss2 - rss0, rss2 - rss1
    assert total_mb < MAX_RSS_GROWTH_MB and second_mb < MAX_ROUND_GROWTH_MB, (total_mb, second_mb)
    outs = first + second
    lat = np.array([x for o in outs for x in o["latencies"]]) * 1e3
    assert len(lat) == 2 * N_CLIENTS * N_CHANGES
    clients = [o["client"] for o in outs] + [warm, late]
    sent, received = sum(c.sent for c in clients), sum(c.received for c in clients)
    per_change = sum(c.after_replay for c in clients) / len(lat)
    frames_to_seen = np.array([x for o in outs for x in o["frames"]])
    # bounded by counts, not seconds: the updates a change costs all clients together, and the frames a client
    # reads from sending a change to seeing its effect (the other clients' changes arrive in between)
    assert per_change <= MAX_MESSAGES_PER_CHANGE and frames_to_seen.max() <= MAX_FRAMES_TO_SEEN, (
        per_change, frames_to_seen.max())
    with capsys.disabled():
        print(f"\nviewer load: {N_CLIENTS} clients x {N_CHANGES} changes (a reconnect each), 2 rounds "
              f"({took1:.1f} s, {took2:.1f} s); messages sent {sent}, received {received} (in "
              f"{sum(c.frames for c in clients)} frames); server errors {len(app.errors)}; memory growth "
              f"{total_mb:.1f} MB (second round {second_mb:+.1f} MB; replay buffer {kept1} -> {kept2} messages); {per_change:.0f} messages per change; update seen by the clients after "
              f"{np.median(frames_to_seen):.0f} frames (median), median {np.median(lat):.0f} ms, p95 {np.percentile(lat, 95):.0f} ms (n={len(lat)})")
