"""Hostile or careless clients (issue 11, items 7 and 9): bounded strings, escaped logs, a
history bounded by configuration, status codes for requests gRPC could not parse."""
import grpc

from conftest import Holder, code_of, latest


def stub_of(d, stubs):
    pb, rpc = stubs
    return rpc.ShoulderStub(grpc.insecure_channel(d.target))


def test_every_client_string_is_bounded_with_a_clear_error(daemon, stubs):
    pb, _ = stubs
    s = stub_of(daemon, stubs)
    code, details = code_of(lambda: s.AcquireLease(pb.AcquireLeaseRequest(client_name="n" * 16_000)))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and details == "client_name: 16000 bytes; at most 64", details
    h = Holder(s, pb)
    try:
        code, details = code_of(lambda: s.ResetFault(pb.ResetFaultRequest(lease_id=h.lease, reason="r" * 5000)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and details.startswith("reason: 5000 bytes"), details
        code, details = code_of(lambda: s.InjectFault(pb.InjectFaultRequest(lease_id=h.lease, script="#" * 20_000)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and details.startswith("script: 20000 bytes"), details
        code, details = code_of(lambda: s.Arm(pb.ArmRequest(lease_id="l" * 1000)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and details.startswith("lease_id: 1000 bytes"), details
    finally:
        h.close()
    # An e-stop is never refused for its reason (an outside test found a 1025-byte one left HV on):
    # it takes effect, and the reason is cut to its bound in the history.
    assert s.EStop(pb.EStopRequest(reason="x" * 100_000)).state == pb.SUPERVISOR_STATE_ESTOPPED
    assert latest(s, pb).state == pb.SUPERVISOR_STATE_ESTOPPED
    log = s.GetFaultLog(pb.GetFaultLogRequest())
    long = [(len(line), line[:300]) for line in log.json_lines if len(line) >= 4096]
    assert not long, long


def test_names_cannot_forge_log_lines(start_daemon, stubs):
    pb, _ = stubs
    d = start_daemon()
    s = stub_of(d, stubs)
    forged = "x\r\n[info] lease acquired by 'admin'\x1b[2J"
    lease = s.AcquireLease(pb.AcquireLeaseRequest(client_name=forged)).lease_id
    info = s.GetInfo(pb.GetInfoRequest())
    assert "\n" not in info.lease_holder and "\r" not in info.lease_holder and "\x1b" not in info.lease_holder
    assert "\\r\\n" in info.lease_holder, info.lease_holder
    s.ReleaseLease(pb.ReleaseLeaseRequest(lease_id=lease))
    s.EStop(pb.EStopRequest(reason="a\nb\x1b[31m"))
    events = read_events(s, pb, timeout=3)
    assert any("a\\nb\\x1b[31m" in e.text for e in events), [e.text for e in events]
    d.stop()
    err = d.proc.stderr.read()
    lines = [l for l in err.splitlines() if "lease acquired by 'admin'" in l]
    assert all(l.count("[shoulderd]") == 1 and "\\r\\n" in l for l in lines), lines
    assert "\x1b" not in err


def read_events(s, pb, n_max=100_000, timeout=5):
    out = []
    try:
        for e in s.StreamEvents(pb.StreamEventsRequest(replay=True), timeout=timeout):
            out.append(e)
            if len(out) >= n_max:
                break
    except grpc.RpcError as e:
        assert e.code() == grpc.StatusCode.DEADLINE_EXCEEDED, e
    return out


def test_the_event_history_is_bounded_by_its_byte_budget(start_daemon, stubs, tmp_path):
    pb, _ = stubs
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("service: {event_history: {max_events: 100000, max_bytes: 262144}}\n")
    d = start_daemon(args=["--config", str(cfg)])
    s = stub_of(d, stubs)
    for i in range(400):
        s.EStop(pb.EStopRequest(reason=f"{i:04d} " + "y" * 1000))
    events = read_events(s, pb, timeout=5)
    held = sum(len(e.text) + len(e.json) for e in events)
    assert 0 < held <= 262144, f"{len(events)} events holding {held} bytes against a 262144-byte budget"
    assert len(events) < 400, "nothing was evicted"
    assert "0399" in events[-1].text  # the newest are kept
    # Event texts are bounded and escaped too.
    assert all(len(e.text) <= 4096 + 32 for e in events)


def test_an_unparseable_request_is_invalid_argument_with_a_message(daemon, stubs):
    ch = grpc.insecure_channel(daemon.target)
    arm = ch.unary_unary("/hasel.shoulder.v1.Shoulder/Arm", request_serializer=None, response_deserializer=None)
    for body in (b"\xff\xff\xff", b"\x0a\x02\xff\xfe"):  # not protobuf; lease_id not UTF-8
        code, details = code_of(lambda: arm(body))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "cannot be parsed" in details, (body, code, details)
    # The same for StreamState, whose handler parses its own request (it is a raw method: the
    # fan-out encodes each tick once for every subscriber).
    stream = ch.unary_stream("/hasel.shoulder.v1.Shoulder/StreamState", request_serializer=None, response_deserializer=None)
    for body in (b"\xff\xff\xff", b"\x09\x00"):  # not protobuf; rate_hz (a double) cut short
        code, details = code_of(lambda: list(stream(body, timeout=5)))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "cannot be parsed" in details, (body, code, details)
    # Well-formed bytes stream RigStates, as with the generated stub.
    it = stream(stubs[0].StreamStateRequest(rate_Hz=50).SerializeToString(), timeout=5)
    first = stubs[0].RigState.FromString(next(it))
    assert first.sequence > 0 and first.t_s > 0, first
    it.cancel()
    # A method the service does not have stays UNIMPLEMENTED.
    nope = ch.unary_unary("/hasel.shoulder.v1.Shoulder/Nope", request_serializer=None, response_deserializer=None)
    assert code_of(lambda: nope(b""))[0] == grpc.StatusCode.UNIMPLEMENTED


def test_invalid_utf8_cannot_flood_the_log(start_daemon):
    d = start_daemon()
    arm = grpc.insecure_channel(d.target).unary_unary("/hasel.shoulder.v1.Shoulder/Arm", request_serializer=None,
                                                     response_deserializer=None)
    for _ in range(200):
        code_of(lambda: arm(b"\x0a\x02\xff\xfe"))
    d.stop()
    lines = [l for l in d.proc.stderr.read().splitlines() if "UTF-8" in l]
    assert 1 <= len(lines) <= 2, f"{len(lines)} log lines for 200 bad requests"


TOKEN = "operator-token-0123456789"


def test_authorization_headers_two_or_oversized_get_unauthenticated(start_daemon, stubs, tmp_path):
    pb, rpc = stubs
    tokens = tmp_path / "tokens.yaml"
    tokens.write_text(f'tokens:\n  - {{name: otto, role: operator, token: "{TOKEN}"}}\n')
    d = start_daemon(args=["--tokens", str(tokens)])
    s = rpc.ShoulderStub(grpc.insecure_channel(d.target))
    good = (("authorization", "Bearer " + TOKEN),)
    code, details = code_of(lambda: s.GetInfo(pb.GetInfoRequest(), metadata=good + (("authorization", "Bearer other"),)))
    assert code == grpc.StatusCode.UNAUTHENTICATED and details == "authorization: 2 headers; send exactly one", details
    code, details = code_of(lambda: s.GetInfo(pb.GetInfoRequest(), metadata=(("authorization", "Bearer " + "a" * 10_000),)))
    assert code == grpc.StatusCode.UNAUTHENTICATED and details == "authorization: 10007 bytes; at most 4096", details
    # The connection survived it (before: gRPC's 8 KiB metadata limit closed the socket).
    assert s.GetInfo(pb.GetInfoRequest(), metadata=good).caller_role == pb.ROLE_OPERATOR


def test_observers_reading_a_large_fault_log_never_hold_up_a_heartbeat_or_an_estop(start_daemon, stubs, tmp_path):
    """Issue 11, item 8: GetFaultLog read and parsed the whole safety log on a gRPC callback thread.
    Four observers reading a 40 MB log (a long soak leaves more) held every thread a heartbeat
    needs: against the old binary no heartbeat was answered for 12 s and the lease expired. Now
    file reads run on a worker of their own and read the log from its tail."""
    import json
    import threading
    import time

    pb, rpc = stubs
    runs = tmp_path / "runs"
    runs.mkdir()
    box = [{"tick": i, "commanded_kV": [1.1, 2.2, 3.3, 4.4], "sensing_V": [3.1, 3.2, 3.3, 3.4]} for i in range(400)]
    line = json.dumps({"event": "fault", "code": "watchdog", "black_box": box}) + "\n"
    seeded = 40_000_000 // len(line)
    with open(runs / "safety-log.jsonl", "w") as f:
        f.write(line * seeded)
    d = start_daemon(runs_dir=runs)
    s = rpc.ShoulderStub(grpc.insecure_channel(d.target))
    stop, reads = threading.Event(), []

    def observe():
        o = rpc.ShoulderStub(grpc.insecure_channel(d.target))
        while not stop.is_set():
            try:
                r = o.GetFaultLog(pb.GetFaultLogRequest(max_entries=10000), timeout=60)
                reads.append(len(r.json_lines))
            except grpc.RpcError:
                time.sleep(0.01)

    observers = [threading.Thread(target=observe, daemon=True) for _ in range(4)]
    for t in observers:
        t.start()
    try:
        h = Holder(s, pb, "beside-observers")
        try:
            time.sleep(0.5)  # the observers' reads are in flight
            slow = []
            for _ in range(10):
                t0 = time.monotonic()
                code, details = code_of(lambda: s.Heartbeat(pb.HeartbeatRequest(lease_id=h.lease), timeout=2.0))
                slow += [] if code == grpc.StatusCode.OK else [f"{code.name} after {time.monotonic() - t0:.2f} s: {details}"]
                time.sleep(0.05)
            assert not slow, f"heartbeats beside four fault-log readers: {slow}; background heartbeat: {h.hb.error or 'ok'}"
            assert h.hb.error is None, h.hb.error
        finally:
            h.close()
        # The e-stop is answered too, for anyone.
        assert s.EStop(pb.EStopRequest(reason="beside readers"), timeout=2.0).state == pb.SUPERVISOR_STATE_ESTOPPED
    finally:
        stop.set()
        for t in observers:
            t.join(timeout=90)
    assert reads and min(reads) >= seeded, f"fault-log reads answered: {len(reads)}, entries {reads[:3]} of {seeded} seeded"
