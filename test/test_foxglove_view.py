"""The Foxglove view as a Foxglove app sees it: a real WebSocket client, and the MCAP file."""

import asyncio
import base64
import json
import struct
import time

from conftest import DEADLINE
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.rig_layout import drawn_link_length, rig_layout
from musculo_ros.core.rig_scene import rig_scene
from musculo_ros.nodes.foxglove_view import (FoxgloveView, MONITOR_TOPIC, SCENE_TOPIC, SCHEMAS,
                                             TENSIONS_TOPIC, THETA_D_TOPIC, THETA_TOPIC)
import numpy as np
import pytest
from websockets.asyncio.client import connect

# The SDK's server (0.30) speaks the protocol as foxglove.sdk.v1, the name the
# Foxglove app offers first; the client offers the older name too, as the app does.
SUBPROTOCOL = 'foxglove.sdk.v1'
OFFERED = [SUBPROTOCOL, 'foxglove.websocket.v1']
ALL_TOPICS = {SCENE_TOPIC, THETA_TOPIC, THETA_D_TOPIC, TENSIONS_TOPIC, MONITOR_TOPIC}
# The Foxglove WebSocket protocol's binary "message data": opcode 1, then the
# subscription id (uint32) and the log time (uint64), little-endian.
MESSAGE_DATA = 0x01
_HEADER = struct.Struct('<BIQ')


@pytest.fixture
def config():
    return config_from_parameters({})


def _scene(config, theta):
    return rig_scene(config.geometry, drawn_link_length(config.geometry),
                     config.control.max_tension, theta, theta_d=config.theta_d,
                     tensions=(7.84, 5.5), monitor_state='converging')


def _decoder(channel):
    """Return a function decoding the protobuf messages of an advertised channel."""
    assert channel['encoding'] == 'protobuf' and channel['schemaEncoding'] == 'protobuf'
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(
        pool.FindMessageTypeByName(channel['schemaName'])).FromString


async def _first_message(url, topic, send):
    """Connect, take the advertised channels, subscribe to ``topic``; return one message."""
    async with connect(url, subprotocols=OFFERED, open_timeout=DEADLINE) as socket:
        assert socket.subprotocol == SUBPROTOCOL
        channels = {}
        deadline = time.monotonic() + DEADLINE
        while set(channels) != ALL_TOPICS:
            frame = json.loads(await asyncio.wait_for(socket.recv(),
                                                      deadline - time.monotonic()))
            if frame['op'] == 'advertise':
                channels.update({c['topic']: c for c in frame['channels']})
        assert set(channels) == ALL_TOPICS
        await socket.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': 7, 'channelId': channels[topic]['id']}]}))
        # The server sends only what is logged once the subscription is in.
        while True:
            send()
            try:
                frame = await asyncio.wait_for(socket.recv(), 0.05)
            except asyncio.TimeoutError:
                assert time.monotonic() < deadline, 'no message on the subscribed channel'
                continue
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                opcode, subscription, log_time = _HEADER.unpack_from(frame)
                assert subscription == 7 and log_time > 0
                return channels[topic], frame[_HEADER.size:]


def test_a_websocket_client_gets_the_channels_and_a_scene_of_the_model(config):
    view = FoxgloveView(port=0)
    theta = 0.4321
    try:
        channel, payload = asyncio.run(_first_message(
            f'ws://127.0.0.1:{view.port}', SCENE_TOPIC,
            lambda: view.log(_scene(config, theta), time.time_ns())))
    finally:
        view.close()
    assert channel['schemaName'] == 'foxglove.SceneUpdate'
    update = _decoder(channel)(payload)
    entities = {entity.id: entity for entity in update.entities}
    layout = rig_layout(config.geometry, theta)
    for muscle in (1, 2):
        entity = entities[f'muscles/{muscle}']
        assert entity.frame_id == 'rig_base'
        (line,) = entity.lines
        points = np.array([[p.x, p.y] for p in line.points])
        np.testing.assert_allclose(points, layout.muscle_path(muscle), rtol=0.0, atol=1e-12)
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
        np.testing.assert_allclose(lengths, config.geometry.segment_lengths(theta)[
            2 * (muscle - 1):2 * muscle], rtol=0.0, atol=1e-12)
    spheres = entities['routing_points/0'].spheres
    np.testing.assert_allclose([[s.pose.position.x, s.pose.position.y] for s in spheres],
                               layout.routing_points.reshape(6, 2), rtol=0.0, atol=1e-12)
    assert len(entities['link/0'].lines) == 1 and len(entities['ghost/0'].lines) == 1
    assert 'monitor: converging' in entities['text/0'].texts[0].text


def test_the_value_channels_carry_theta_in_json(config):
    view = FoxgloveView(port=0)
    try:
        channel, payload = asyncio.run(_first_message(
            f'ws://127.0.0.1:{view.port}', THETA_TOPIC,
            lambda: view.log(_scene(config, -0.25), time.time_ns())))
    finally:
        view.close()
    assert channel['encoding'] == 'json' and channel['schemaEncoding'] == 'jsonschema'
    assert json.loads(channel['schema']) == SCHEMAS[THETA_TOPIC]
    assert json.loads(payload) == {'theta': -0.25}


def test_with_no_client_and_no_mcap_file_no_scene_is_built(config):
    view = FoxgloveView(port=0)
    try:
        for k in range(3):
            view.log(_scene(config, 0.1 * k), time.time_ns())
        assert view.scenes_sent == 0
    finally:
        view.close()


def test_the_view_logs_the_same_scene_into_an_mcap_file(tmp_path, config):
    path = tmp_path / 'view.mcap'
    view = FoxgloveView(port=0, mcap_path=str(path))
    for k in range(3):
        view.log(_scene(config, 0.1 * k), 1_000_000_000 + k)
    view.close()
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        topics = [channel.topic for _, channel, _ in reader.iter_messages()]
    assert set(topics) == ALL_TOPICS
    assert topics.count(SCENE_TOPIC) == 3 and topics.count(THETA_TOPIC) == 3
    assert view.scenes_sent == 3


def test_a_port_in_use_and_an_existing_mcap_file_are_refused_by_name(tmp_path):
    first = FoxgloveView(port=0)
    try:
        with pytest.raises(InvalidParameter, match=f'foxglove_port: cannot listen on '
                                                   f'127.0.0.1:{first.port}'):
            FoxgloveView(port=first.port)
    finally:
        first.close()
    existing = tmp_path / 'old.mcap'
    existing.write_bytes(b'')
    with pytest.raises(InvalidParameter, match='foxglove_mcap: cannot create'):
        FoxgloveView(port=0, mcap_path=str(existing))
