"""The live Foxglove server (`hrc-cell run --foxglove`): a WebSocket client speaking the
Foxglove WebSocket protocol subscribes to /cell/scene and /cell/state and receives the cell's
scene and state while the simulated cell runs.

The client offers the protocol under both its names: ``foxglove.websocket.v1`` (ws-protocol)
and ``foxglove.sdk.v1``, the name under which the Foxglove SDK serves the same protocol (every
foxglove-sdk release on the registry, 0.12 to 0.30, accepts only the new name)."""

from __future__ import annotations

import asyncio
import json
import struct

import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from runtime.controller.settings import parse_station
from runtime.hmi.web import HmiError

pytestmark = pytest.mark.timeout(120)

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


def _decoder(schema_name: str, schema_b64: str):
    import base64

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def _watch(url: str, topics: tuple[str, ...], n_scene: int, timeout_s: float) -> dict:
    got: dict = {"channels": {}, "scene": [], "state": []}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10) as ws:
        got["subprotocol"] = ws.subprotocol
        subs: dict[int, str] = {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while loop.time() < deadline and (len(got["scene"]) < n_scene or not got["state"]):
            msg = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - loop.time()))
            if isinstance(msg, str):
                op = json.loads(msg)
                if op["op"] == "serverInfo":
                    got["server"] = op
                elif op["op"] == "advertise":
                    for ch in op["channels"]:
                        got["channels"][ch["topic"]] = ch
                    want = [{"id": i + 1, "channelId": got["channels"][t]["id"]}
                            for i, t in enumerate(topics) if t in got["channels"]]
                    subs = {w["id"]: t for w, t in zip(want, topics, strict=False)}
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": want}))
                continue
            assert msg[0] == 0x01  # message data: opcode, subscription id, log time, payload
            sub_id, log_ns = struct.unpack_from("<IQ", msg, 1)
            topic = subs[sub_id]
            payload = msg[13:]
            if topic == "/cell/scene":
                got["scene"].append((log_ns, payload))
            else:
                got["state"].append(json.loads(payload))
    return got


def test_a_foxglove_client_receives_the_scene_and_the_state_while_the_cell_runs(live):
    s = live(pace=8.0)
    fox = s.start_foxglove(port=0)
    assert fox.url.startswith("ws://127.0.0.1:")
    got = asyncio.run(_watch(fox.url, ("/cell/scene", "/cell/state"), 25, 60.0))
    assert got["subprotocol"] == "foxglove.sdk.v1"
    assert {"/cell/scene", "/cell/state", "/cell/decision", "/cell/model_check"} <= set(
        got["channels"])
    scene_ch = got["channels"]["/cell/scene"]
    assert scene_ch["schemaName"] == "foxglove.SceneUpdate" and scene_ch["encoding"] == \
        "protobuf"
    assert got["channels"]["/cell/state"]["encoding"] == "json"
    assert len(got["scene"]) >= 25 and got["state"]
    assert got["server"]["capabilities"] == []  # read-only: nothing can be commanded
    cls = _decoder(scene_ch["schemaName"], scene_ch["schema"])
    tcps, boxes = [], set()
    for _, payload in got["scene"]:
        upd = cls.FromString(payload)
        ents = {e.id: e for e in upd.entities}
        assert {"robot_base", "pick", "tcp"} <= set(ents)
        boxes |= {i for i in ents if i.startswith("box/")}
        p = ents["tcp"].spheres[0].pose.position
        tcps.append((round(p.x, 3), round(p.y, 3), round(p.z, 3)))
    assert boxes == {f"box/{b.name}" for b in s.cfg.robot.boxes}
    assert len(set(tcps)) > 3  # the robot moved while we watched
    states = {m["state"] for m in got["state"]}
    assert states <= {"idle", "homing", "picking", "selecting", "placing", "paused",
                      "waiting_for_boxes", "stopped"} and states
    assert all(0.0 <= m["s"] <= 1.0 for m in got["state"] if m["s"] is not None)
    assert fox.sent > 0


def test_the_foxglove_server_stays_off_the_network_unless_allowed(tmp_path):
    from runtime.config import load_scenario

    cfg = load_scenario("paper-real")
    with pytest.raises(ValueError, match=r"hmi.foxglove_host: the Foxglove server would be "
                                         r"reachable from the network on '0.0.0.0'"):
        parse_station({"hmi": {"foxglove_host": "0.0.0.0"}}, "st.toml", cfg)
    st = parse_station({"hmi": {"foxglove_host": "0.0.0.0", "foxglove_network": True}},
                       "st.toml", cfg)
    assert st.hmi.foxglove_network
    from runtime.hmi.foxglove import FoxgloveServer

    class Feed:
        layout: dict = {}

    with pytest.raises(HmiError, match="foxglove_network = true"):
        FoxgloveServer(Feed(), host="10.1.2.3")  # never started: nothing listens
