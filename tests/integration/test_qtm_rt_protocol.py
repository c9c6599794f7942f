"""qtm-sim as a stand-in for QTM, checked by a client of its own (issue 15, item 8; docs/MOCAP.md).

This client is written from the RT protocol's documentation (shared/reference/qtm-rt-protocol.md and
the public Real-Time-Protocol-Documentation the SDKs implement), over raw sockets: it imports
nothing of the project's, so the project's own client cannot hide a mistake the server shares
with it. It covers every component the SDKs offer in StreamFrames and GetCurrentFrame, the
GetParameters XML (parsed, with the fields the C++ SDK reads), each command, older protocol
versions, frame numbers across connections with divisors, UDP, and base port 0.

Every wait is bounded by a socket timeout or a frame count; nothing asserts a duration.
"""
import math
import pathlib
import socket
import struct
import subprocess
import xml.etree.ElementTree as ET

import pytest

ERROR, COMMAND, XML, DATA, NOMOREDATA, EVENT = 0, 1, 2, 3, 4, 6
COMPONENTS = {  # the protocol's component types, by their StreamFrames names
    "3D": 1, "3DNoLabels": 2, "Analog": 3, "Force": 4, "6D": 5, "6DEuler": 6, "2D": 7, "2DLin": 8, "3DRes": 9,
    "3DNoLabelsRes": 10, "6DRes": 11, "6DEulerRes": 12, "AnalogSingle": 13, "Image": 14, "ForceSingle": 15,
    "GazeVector": 16, "Timecode": 17, "Skeleton": 18, "EyeTracker": 19,
}
NAMES = {v: k for k, v in COMPONENTS.items()}
CAMERA_HZ = 150


class Qtm:
    """One connection: the byte order is the port's (base+1 little-endian, base+2 big-endian)."""

    def __init__(self, port, big_endian=False, welcome=True):
        self.e = ">" if big_endian else "<"
        self.s = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.events = []
        if welcome:
            t, text = self.packet()
            assert (t, text) == (COMMAND, b"QTM RT Interface connected\0"), (t, text)

    def close(self):
        self.s.close()

    def _exactly(self, n):
        b = b""
        while len(b) < n:
            chunk = self.s.recv(n - len(b))
            if not chunk:
                raise ConnectionError("closed after %d of %d bytes" % (len(b), n))
            b += chunk
        return b

    def packet(self):
        size, kind = struct.unpack(self.e + "II", self._exactly(8))
        assert size >= 8
        return kind, self._exactly(size - 8)

    def send(self, text, kind=COMMAND):
        payload = text.encode() + b"\0"
        self.s.sendall(struct.pack(self.e + "II", 8 + len(payload), kind) + payload)

    def reply(self):
        """The next packet that is not an Event (events are kept)."""
        while True:
            kind, payload = self.packet()
            if kind == EVENT:
                assert len(payload) == 1
                self.events.append(payload[0])
                continue
            return kind, payload

    def cmd(self, text, kind=COMMAND):
        self.send(text, kind)
        k, p = self.reply()
        return k, (p.rstrip(b"\0").decode() if k in (ERROR, COMMAND, XML) else p)

    def event(self):
        while not self.events:
            kind, payload = self.packet()
            if kind == EVENT:
                self.events.append(payload[0])
        return self.events.pop(0)

    def current_frame(self, components):
        """GetCurrentFrame: NoMoreData until the cameras' first frame (a bounded number of asks)."""
        for _ in range(500):
            self.send("GetCurrentFrame " + components)
            k, p = self.reply()
            if k == DATA:
                return parse_data(p, self.e)
            assert k == NOMOREDATA, (k, p[:60])
        raise AssertionError("no frame after 500 GetCurrentFrame")

    def frame(self):
        k, p = self.reply()
        assert k == DATA, (k, p[:60])
        return parse_data(p, self.e)


def parse_data(p, e):
    """A Data packet's payload: (timestamp_us, frame, {component name: parsed})."""
    ts, frame, count = struct.unpack_from(e + "qII", p, 0)
    at, comps = 16, {}
    for _ in range(count):
        size, kind = struct.unpack_from(e + "II", p, at)
        assert 8 <= size <= len(p) - at, (size, len(p) - at)
        body = p[at + 8:at + size]
        name = NAMES[kind]
        n = struct.unpack_from(e + "I", body, 0)[0]
        if name.startswith("6D") or name.startswith("3D"):
            per = {"6D": 48, "6DRes": 52, "6DEuler": 24, "6DEulerRes": 28,
                   "3D": 12, "3DRes": 16, "3DNoLabels": 16, "3DNoLabelsRes": 20}[name]
            assert len(body) == 8 + per * n, (name, len(body), n)
            items = []
            for i in range(n):
                o = 8 + per * i
                if name in ("3DNoLabels", "3DNoLabelsRes"):  # x y z id [residual]
                    items.append(struct.unpack_from(e + ("fffIf" if name.endswith("Res") else "fffI"), body, o))
                else:
                    items.append(struct.unpack_from(e + "f" * (per // 4), body, o))
            comps[name] = items
        elif name in ("2D", "2DLin"):  # camera count, 2D drop rate, out-of-sync rate
            assert len(body) == 8 and n == 0, (name, body)
            comps[name] = n
        else:  # devices, plates, cameras, vectors, timecodes, skeletons: a count first
            assert len(body) == 4 and n == 0, (name, body)
            comps[name] = n
        at += size
    assert at == len(p)
    return ts, frame, comps


def rotation_from_rpy(roll, pitch, yaw):
    """R = Rx(roll) Ry(pitch) Rz(yaw), degrees (QTM's EulerAngles Roll/Pitch/Yaw, docs/MOCAP.md)."""
    a, b, c = (math.radians(v) for v in (roll, pitch, yaw))
    rx = [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
    ry = [[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]]
    rz = [[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]]
    mul = lambda x, y: [[sum(x[i][k] * y[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return mul(mul(rx, ry), rz)


def start_qtm_sim(request, *args):
    binary = pathlib.Path(request.config.getoption("--shoulderd")).parent / "qtm-sim"
    p = subprocess.Popen([str(binary), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    if not line.startswith("listening on 127.0.0.1:"):
        p.kill()
        raise AssertionError(line + p.stderr.read())
    return p, int(line.rsplit(":", 1)[1])


@pytest.fixture(scope="module")
def qtm(request):
    p, le_port = start_qtm_sim(request, "--port", "0", "--body", "shoulder", "--motion", "circle")
    yield le_port - 1  # the base port: base+1 is the little-endian port, base+2 the big-endian one
    p.terminate()
    p.wait(timeout=10)


def test_base_port_0_keeps_qtms_layout_and_the_ports_byte_orders(qtm):
    le = Qtm(qtm + 1)
    be = Qtm(qtm + 2, big_endian=True)  # the welcome parses in big-endian: the header is
    assert le.cmd("ByteOrder") == (COMMAND, "Byte order is little endian")
    assert be.cmd("ByteOrder") == (COMMAND, "Byte order is big endian")
    for c in (le, be):
        assert c.cmd("Version 1.28") == (COMMAND, "Version set to 1.28")
        ts, n, comps = c.current_frame("6D")
        assert n > 0 and len(comps["6D"]) == 1 and abs(comps["6D"][0][2] - 1000.0) < 1e-3
        c.close()


def test_every_component_in_get_current_frame_and_stream_frames(qtm):
    c = Qtm(qtm + 1)
    assert c.cmd("Version 1.28")[0] == COMMAND
    for i, name in enumerate(COMPONENTS):
        ts, n, comps = c.current_frame(name.lower() if i % 2 else name)  # names are case-insensitive
        assert list(comps) == [name], (name, comps)
    # 6D with 3D (the case), and every component at once, as the C++ SDK writes them
    # (a trailing space after the last one).
    assert list(c.current_frame("6D 3D ")[2]) == ["6D", "3D"]
    everything = " ".join(COMPONENTS) + " Analog:1,2 Skeleton:global "
    ts, n, comps = c.current_frame(everything)
    assert sorted(comps) == sorted(COMPONENTS)
    # One frame, so one pose: the 6D variants and the markers agree with each other.
    x, y, z, *r = comps["6D"][0]
    R = [[r[0], r[3], r[6]], [r[1], r[4], r[7]], [r[2], r[5], r[8]]]  # column by column
    assert comps["6DRes"][0][:12] == comps["6D"][0] and comps["6DRes"][0][12] >= 0
    for euler in (comps["6DEuler"][0], comps["6DEulerRes"][0]):
        assert euler[:3] == (x, y, z)
        Re = rotation_from_rpy(*euler[3:6])
        assert all(abs(Re[i][j] - R[i][j]) < 1e-4 for i in range(3) for j in range(3)), (Re, R)
    six = ET.fromstring(c.cmd("GetParameters 6D")[1])
    points = [(float(p.get("X")), float(p.get("Y")), float(p.get("Z"))) for p in six.iter("Point")]
    assert len(points) == 3 and len(comps["3D"]) == 3
    for m, q in zip(comps["3D"], points):  # marker = position + R * point
        want = [(x, y, z)[i] + sum(R[i][k] * q[k] for k in range(3)) for i in range(3)]
        assert all(abs(m[i] - want[i]) < 1e-3 for i in range(3)), (m, want)
    assert [m[:3] for m in comps["3DRes"]] == [m[:3] for m in comps["3D"]]
    assert [m[3] for m in comps["3DNoLabels"]] == [1, 2, 3]
    # Streaming: every component in every frame, until StreamFrames Stop (which has no reply).
    c.send("StreamFrames AllFrames " + everything)
    seen = [c.frame() for _ in range(3)]
    assert all(sorted(f[2]) == sorted(COMPONENTS) for f in seen)
    assert [f[1] for f in seen] == list(range(seen[0][1], seen[0][1] + 3))
    c.send("StreamFrames Stop")
    c.send("QTMVersion")
    assert _skip_frames(c)[0] == COMMAND  # frames sent before the Stop come first
    # An unknown component, or none, is a Parse Error, never a stream that does not come.
    for bad in ("GetCurrentFrame 7D", "GetCurrentFrame", "StreamFrames AllFrames 6D 9D", "StreamFrames Frequency:x 6D",
                "StreamFrames FrequencyDivisor:0 6D", "StreamFrames Sometimes 6D", "StreamFrames AllFrames UDP:0 6D"):
        assert c.cmd(bad) == (ERROR, "Parse Error"), bad
    c.close()


def test_stream_frames_over_udp_sends_whole_packets_to_the_port_given(qtm):
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    u.bind(("127.0.0.1", 0))
    u.settimeout(5)
    c = Qtm(qtm + 1)
    c.send("StreamFrames FrequencyDivisor:3 UDP:127.0.0.1:%d 6DRes 3DNoLabels" % u.getsockname()[1])
    numbers = []
    for _ in range(3):
        d = u.recv(65536)
        size, kind = struct.unpack_from("<II", d, 0)
        assert (size, kind) == (len(d), DATA)  # one whole packet per datagram, with its header
        ts, n, comps = parse_data(d[8:], "<")
        assert sorted(comps) == ["3DNoLabels", "6DRes"]
        numbers.append(n)
    assert all(b - a == 3 for a, b in zip(numbers, numbers[1:])), numbers
    c.send("StreamFrames Stop")
    c.close()
    u.close()


def _skip_frames(c):
    """The reply after a StreamFrames Stop: frames sent before it are dropped."""
    while True:
        k, p = c.reply()
        if k != DATA:
            return k, p.rstrip(b"\0").decode()


def test_get_parameters_answers_xml_with_the_fields_the_sdk_reads(qtm):
    c = Qtm(qtm + 1)
    assert c.cmd("Version 1.28")[0] == COMMAND
    k, text = c.cmd("GetParameters General")
    assert k == XML
    root = ET.fromstring(text)
    assert root.tag == "QTM_Parameters_Ver_1.28"
    g = root.find("General")
    assert int(g.findtext("Frequency")) == CAMERA_HZ  # the SDK's GetSystemFrequency
    for field in ("Capture_Time", "Start_On_External_Trigger", "Start_On_Trigger_NO", "Start_On_Trigger_NC",
                  "Start_On_Trigger_Software", "External_Time_Base/Enabled", "External_Time_Base/Signal_Source",
                  "External_Time_Base/Nominal_Frequency", "Processing_Actions/Tracking",
                  "RealTime_Processing_Actions/Track6DOF", "Reprocessing_Actions/AIM"):
        assert g.findtext(field) is not None, field
    assert g.find("EulerAngles").attrib == {"First": "Roll", "Second": "Pitch", "Third": "Yaw"}
    three = ET.fromstring(c.cmd("GetParameters 3D")[1]).find("The_3D")
    assert three.findtext("AxisUpwards") == "+Z" and three.findtext("CalibrationTime")
    labels = three.findall("Label")
    assert int(three.findtext("Labels")) == len(labels) == 3
    six = ET.fromstring(c.cmd("GetParameters 6D")[1]).find("The_6D")
    body = six.find("Body")
    assert body.findtext("Name") == "shoulder" and body.findtext("Enabled") == "true"
    assert [p.get("Name") for p in body.iter("Point")] == [l.findtext("Name") for l in labels]
    for need in ("Color", "MaximumResidual", "MinimumMarkersInBody", "BoneLengthTolerance", "Filter", "Data_origin",
                 "Data_orientation"):
        assert body.find(need) is not None, need
    assert ET.fromstring(c.cmd("GetParameters Skeleton")[1]).find("Skeletons") is not None
    assert ET.fromstring(c.cmd("GetParameters Skeleton:global")[1]).find("Skeletons") is not None
    both = ET.fromstring(c.cmd("GetParameters 6D 3D")[1])
    assert both.find("The_6D") is not None and both.find("The_3D") is not None
    every = ET.fromstring(c.cmd("getparameters all")[1])
    for tag in ("General", "The_3D", "The_6D", "Analog", "Force", "Image", "Gaze_Vector", "Eye_Tracker", "Skeletons"):
        assert every.find(tag) is not None, tag
    assert c.cmd("GetParameters Calibration")[0] == ERROR
    assert c.cmd("GetParameters Nothing") == (ERROR, "Parse Error")
    assert c.cmd("GetParameters") == (ERROR, "Parse Error")
    c.close()


def test_each_command_gets_an_answer(qtm):
    a, b = Qtm(qtm + 1), Qtm(qtm + 1)
    assert a.cmd("Version 1.28") == (COMMAND, "Version set to 1.28")
    assert a.cmd("Version") == (COMMAND, "Version is 1.28")  # bare: the current version
    assert a.cmd("QTMVersion")[1].startswith("QTM Version is")
    a.send("GetState")
    assert a.event() == 1  # Connected: a live system
    # Commands that change QTM need control first.
    for needs_master in ("Start", "Stop", "New"):
        assert a.cmd(needs_master) == (ERROR, "You must be master to issue this command"), needs_master
    assert a.cmd("TakeControl") == (COMMAND, "You are now master")  # no password set
    assert a.cmd("TakeControl secret") == (COMMAND, "You are already master")
    assert b.cmd("TakeControl") == (ERROR, "Another client is already master")
    assert a.cmd("New") == (COMMAND, "Already connected")
    assert a.cmd("Start") == (COMMAND, "Starting measurement")
    assert a.event() == 3 and b.event() == 3  # CaptureStarted, to every client
    assert a.cmd("Start") == (ERROR, "Measurement is already running")
    assert a.cmd("SetQTMEvent step_1") == (COMMAND, "Event set")
    assert a.cmd("Stop") == (COMMAND, "Stopping measurement")
    assert a.event() == 4 and b.event() == 4  # CaptureStopped
    k, text = a.cmd("Start RTFromFile")
    assert k == ERROR and "RT from file" in text
    assert a.cmd("CheckLicense ABC-123") == (COMMAND, "License pass")
    for unmodelled in ("Close", "Save x.qtm", "Load x.qtm", "Calibrate", "GetCaptureC3D", "Trig"):
        k, text = a.cmd(unmodelled)
        assert k == ERROR and "not supported by qtm-sim" in text, (unmodelled, text)
    # An XML packet (the SDK's SendXML) is answered, never left to time out.
    k, text = a.cmd("<QTM_Settings><General><Frequency>100</Frequency></General></QTM_Settings>", kind=XML)
    assert k == ERROR and "Setting parameters failed" in text
    assert b.cmd("<QTM_Settings/>", kind=XML) == (ERROR, "You must be master to issue this command")
    assert a.cmd("ReleaseControl") == (COMMAND, "You are now a regular client")
    assert a.cmd("ReleaseControl") == (COMMAND, "You are already a regular client")
    assert b.cmd("TakeControl pw") == (COMMAND, "You are now master")
    b.close()  # a closed master's control is free again
    assert a.cmd("TakeControl") == (COMMAND, "You are now master")
    assert a.cmd("Dance") == (ERROR, "Parse Error")
    assert a.cmd("ByteOrder BigEndian")[0] == ERROR  # protocol 1.0's; the port fixes it
    a.close()


def test_older_protocol_versions_are_spoken(qtm):
    c = Qtm(qtm + 1)
    for bad in ("Version 1.7", "Version 1.29", "Version 2.0", "Version one"):
        assert c.cmd(bad) == (ERROR, "Version NOT supported"), bad
    assert c.cmd("Version 1.19") == (COMMAND, "Version set to 1.19")
    root = ET.fromstring(c.cmd("GetParameters 6D General")[1])
    assert root.tag == "QTM_Parameters"  # the root before 1.21
    assert root.find("The_6D").findtext("Bodies") == "1" and root.find("The_6D/Body").findtext("Name") == "shoulder"
    assert int(root.findtext("General/Frequency")) == CAMERA_HZ
    c.send("GetLastEvent")  # the pre-1.10 name of GetState
    assert c.event() in (1, 3, 4)
    assert len(c.current_frame("6DEuler")[2]["6DEuler"]) == 1
    c.close()


def test_frame_numbers_come_from_one_camera_clock_for_every_connection(qtm):
    rates = {"FrequencyDivisor:3": 3, "Frequency:50": 3, "AllFrames": 1, "Frequency:1000": 1, "Frequency:150": 1}
    conns = {r: Qtm(qtm + 1) for r in rates}
    for r, c in conns.items():
        c.send("StreamFrames %s 6D" % r)
    got = {r: [c.frame() for _ in range(8)] for r, c in conns.items()}
    for r, c in conns.items():
        c.send("StreamFrames Stop")
    by_number = {}
    for r, frames in got.items():
        numbers = [f[1] for f in frames]
        steps = {b - a for a, b in zip(numbers, numbers[1:])}
        # A divisor, or a Frequency of 50 from 150 Hz cameras, steps by 3; a Frequency above the
        # camera rate never repeats a frame or makes one up.
        assert steps == {rates[r]}, (r, numbers)
        assert all(n % rates[r] == 0 for n in numbers), (r, numbers)
        for ts, n, comps in frames:
            assert ts == round(n * 1e6 / CAMERA_HZ), (r, n, ts)  # the camera's time of that frame
            by_number.setdefault(n, []).append(comps["6D"][0])
    # A frame seen by two connections is the same frame: the same pose.
    shared = [poses for poses in by_number.values() if len(poses) > 1]
    assert shared and all(p == poses[0] for poses in shared for p in poses)
    for c in conns.values():
        c.close()


def test_bad_input_gets_an_error_and_the_server_goes_on(qtm):
    c = Qtm(qtm + 1)
    c.s.sendall(struct.pack("<II", 4, COMMAND))  # a size below the header
    k, text = c.reply()
    assert k == ERROR and b"Protocol error" in text
    with pytest.raises((ConnectionError, OSError)):
        c.packet()  # and the connection is closed
    c.close()
    d = Qtm(qtm + 1)
    d.s.sendall(struct.pack("<II", 12, COMMAND) + b"abcd")  # text without its NUL
    assert d.reply() == (ERROR, b"Parse Error\0")
    d.s.sendall(struct.pack("<II", 9, DATA) + b"x")  # a packet type a client does not send
    assert d.reply() == (ERROR, b"Parse Error\0")
    assert d.cmd("QTMVersion")[0] == COMMAND
    d.close()


def test_qtm_probe_reports_the_negotiated_protocol_after_a_fallback(request):
    p, le_port = start_qtm_sim(request, "--port", "0", "--max-version", "25")
    try:
        probe = pathlib.Path(request.config.getoption("--shoulderd")).parent / "qtm-probe"
        out = subprocess.run([str(probe), "--port", str(le_port - 1), "--seconds", "0.3"], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert "protocol 1.25," in out.stdout, out.stdout
    finally:
        p.terminate()
        p.wait(timeout=10)
