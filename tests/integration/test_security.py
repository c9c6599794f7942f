"""Who may do what, over plaintext and over TLS (with and without client certificates): tokens and
roles, every status code, lease steal, binding rules. Certificates are made here with openssl."""
import subprocess
import time

import grpc
import pytest

from conftest import Authed, Heartbeat, code_of, latest, wait_state

TOKENS = {"observer": "observer-token-0123456789", "operator": "operator-token-0123456789",
          "admin": "admin-token-0123456789abcd"}


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """A CA, a server certificate for 127.0.0.1/localhost, a client certificate, and a second CA
    that signed none of them."""
    d = tmp_path_factory.mktemp("pki")

    def sh(*args):
        subprocess.run(args, check=True, capture_output=True, cwd=d)

    for ca in ("ca", "other-ca"):
        sh("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{ca}.key", "-out", f"{ca}.pem",
           "-days", "2", "-subj", f"/CN=hasel test {ca}")
    (d / "san.ext").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    for who in ("server", "client"):
        sh("openssl", "req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{who}.key", "-out", f"{who}.csr",
           "-subj", f"/CN=hasel test {who}")
        sh("openssl", "x509", "-req", "-in", f"{who}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
           "-out", f"{who}.pem", "-days", "2", "-extfile", "san.ext")
    return d


@pytest.fixture(scope="module")
def tokens_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("tok") / "tokens.yaml"
    p.write_text("tokens:\n" + "".join(f"  - {{name: {r}-user, role: {r}, token: \"{t}\"}}\n" for r, t in TOKENS.items()))
    return p


def make_channel(d, mode, pki, ca="ca.pem", client_cert=True):
    if mode == "plaintext":
        return grpc.insecure_channel(d.target)
    kw = {"root_certificates": (pki / ca).read_bytes()}
    if mode == "mtls" and client_cert:
        kw.update(private_key=(pki / "client.key").read_bytes(), certificate_chain=(pki / "client.pem").read_bytes())
    return grpc.secure_channel(d.target, grpc.ssl_channel_credentials(**kw))


def server_args(mode, pki, tokens_file):
    args = ["--tokens", str(tokens_file)]
    if mode in ("tls", "mtls"):
        args += ["--tls-cert", str(pki / "server.pem"), "--tls-key", str(pki / "server.key")]
    if mode == "mtls":
        args += ["--tls-client-ca", str(pki / "ca.pem")]
    return args


@pytest.mark.parametrize("mode", ["plaintext", "tls", "mtls"])
def test_every_status_code_by_role(start_daemon, stubs, pki, tokens_file, mode):
    pb, rpc = stubs
    d = start_daemon(args=server_args(mode, pki, tokens_file))
    ch = make_channel(d, mode, pki)
    raw = rpc.ShoulderStub(ch)
    obs, op, adm = (Authed(raw, TOKENS[r]) for r in ("observer", "operator", "admin"))
    wrong = Authed(raw, "not-a-token-at-all-000")

    # UNAUTHENTICATED: no token, a wrong token; for reads, streams and e-stop alike.
    for stub in (raw, wrong):
        for call in (lambda s=stub: s.GetInfo(pb.GetInfoRequest()),
                     lambda s=stub: next(iter(s.StreamState(pb.StreamStateRequest()))),
                     lambda s=stub: s.EStop(pb.EStopRequest(reason="x")),
                     lambda s=stub: s.AcquireLease(pb.AcquireLeaseRequest())):
            code, details = code_of(call)
            assert code == grpc.StatusCode.UNAUTHENTICATED and "authorization" in details, (mode, code, details)

    # The observer reads and streams but may not take the lease.
    info = obs.GetInfo(pb.GetInfoRequest())
    assert info.caller_role == pb.ROLE_OBSERVER and latest(obs, pb).state == pb.SUPERVISOR_STATE_DISARMED
    code, details = code_of(lambda: obs.AcquireLease(pb.AcquireLeaseRequest(client_name="obs")))
    assert code == grpc.StatusCode.PERMISSION_DENIED and "observer" in details and "operator" in details

    # The operator takes it and commands; a command without it or from the wrong holder is denied.
    lease = op.AcquireLease(pb.AcquireLeaseRequest(client_name="op")).lease_id
    hb = Heartbeat(op, pb, lease)
    try:
        code, details = code_of(lambda: obs.Arm(pb.ArmRequest(lease_id=lease)))
        assert code == grpc.StatusCode.PERMISSION_DENIED and "role" in details  # the right lease, the wrong role
        code, details = code_of(lambda: adm.Arm(pb.ArmRequest(lease_id="guess")))
        assert code == grpc.StatusCode.PERMISSION_DENIED and "lease_id" in details
        code, details = code_of(lambda: op.StealLease(pb.StealLeaseRequest(reason="mine")))
        assert code == grpc.StatusCode.PERMISSION_DENIED and "admin" in details
        code, details = code_of(lambda: op.SetLimits(pb.SetLimitsRequest(lease_id=lease, channel="phi1", limit_kV=4, slew_kV_per_s=50)))
        assert code == grpc.StatusCode.PERMISSION_DENIED and "admin" in details
        # FAILED_PRECONDITION: the wrong state.
        code, details = code_of(lambda: op.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease, hold=pb.Hold(duration_s=1))))
        assert code == grpc.StatusCode.FAILED_PRECONDITION and "armed" in details
        # INVALID_ARGUMENT names the field.
        code, details = code_of(lambda: op.RunTrajectory(pb.RunTrajectoryRequest(lease_id=lease, circle=pb.Circle(period_s=-1, radius_mm=5))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT and "circle.period_s" in details
        # E-stop from the observer while the operator holds the lease.
        assert obs.EStop(pb.EStopRequest(reason="observer stop")).state == pb.SUPERVISOR_STATE_ESTOPPED
        assert wait_state(obs, pb, {pb.SUPERVISOR_STATE_ESTOPPED}).state == pb.SUPERVISOR_STATE_ESTOPPED
        op.ResetFault(pb.ResetFaultRequest(lease_id=lease, reason="security test"))

        # The admin steals the lease (logged); the old holder is then denied.
        events = adm.StreamEvents(pb.StreamEventsRequest(replay=True))
        stolen = adm.StealLease(pb.StealLeaseRequest(client_name="adm", reason="operator unreachable"))
        hb.stop = True
        hb2 = Heartbeat(adm, pb, stolen.lease_id)
        try:
            code, details = code_of(lambda: op.Arm(pb.ArmRequest(lease_id=lease)))
            assert code == grpc.StatusCode.PERMISSION_DENIED and "adm" in details
            for e in events:
                if e.kind == "lease" and "stolen" in e.text:
                    assert "op" in e.text and "operator unreachable" in e.text
                    break
            events.cancel()
            # Admin limits: while disarmed, shown by GetInfo, logged in the safety log.
            r = adm.SetLimits(pb.SetLimitsRequest(lease_id=stolen.lease_id, channel="theta2", limit_kV=4.0, slew_kV_per_s=50))
            assert r.state == pb.SUPERVISOR_STATE_DISARMED
            ch3 = obs.GetInfo(pb.GetInfoRequest()).channels[3]
            assert ch3.name == "theta2" and ch3.limit_kV == 4.0 and ch3.slew_kV_per_s == 50
            code, details = code_of(lambda: adm.SetLimits(pb.SetLimitsRequest(lease_id=stolen.lease_id, channel="theta2", limit_kV=6.0, slew_kV_per_s=50)))
            assert code == grpc.StatusCode.INVALID_ARGUMENT and "limit_kV" in details and "5.5" in details
            # Faster than the simulated amplifier's own 300 kV/s: refused, naming it (regression).
            code, details = code_of(lambda: adm.SetLimits(pb.SetLimitsRequest(lease_id=stolen.lease_id, channel="theta2", limit_kV=4.0, slew_kV_per_s=500)))
            assert code == grpc.StatusCode.INVALID_ARGUMENT and "slew_kV_per_s = 500" in details and "amplifier" in details, details
            code, details = code_of(lambda: adm.SetLimits(pb.SetLimitsRequest(lease_id=stolen.lease_id, channel="elbow", limit_kV=4, slew_kV_per_s=50)))
            assert code == grpc.StatusCode.INVALID_ARGUMENT and "channel" in details
        finally:
            hb2.stop = True
    finally:
        hb.stop = True
    t0 = time.time()
    while '"kind":"limits"' not in (d.runs_dir / "safety-log.jsonl").read_text() and time.time() - t0 < 5:
        time.sleep(0.02)  # the log thread writes every 10 ms
    log = (d.runs_dir / "safety-log.jsonl").read_text()
    assert '"kind":"limits"' in log and '"new_limit_kV":4.0' in log


def test_tls_refuses_a_client_that_trusts_another_ca(start_daemon, stubs, pki, tokens_file):
    pb, rpc = stubs
    d = start_daemon(args=server_args("tls", pki, tokens_file))
    stub = Authed(rpc.ShoulderStub(make_channel(d, "tls", pki, ca="other-ca.pem")), TOKENS["admin"])
    code, _ = code_of(lambda: stub.GetInfo(pb.GetInfoRequest(), timeout=5))
    assert code == grpc.StatusCode.UNAVAILABLE  # the handshake fails: the server's certificate is not trusted
    # A plaintext client cannot talk to a TLS port either.
    code, _ = code_of(lambda: Authed(rpc.ShoulderStub(grpc.insecure_channel(d.target)), TOKENS["admin"]).GetInfo(pb.GetInfoRequest(), timeout=5))
    assert code == grpc.StatusCode.UNAVAILABLE


def test_mtls_refuses_a_client_without_a_certificate(start_daemon, stubs, pki, tokens_file):
    pb, rpc = stubs
    d = start_daemon(args=server_args("mtls", pki, tokens_file))
    stub = Authed(rpc.ShoulderStub(make_channel(d, "mtls", pki, client_cert=False)), TOKENS["admin"])
    code, _ = code_of(lambda: stub.GetInfo(pb.GetInfoRequest(), timeout=5))
    assert code == grpc.StatusCode.UNAVAILABLE
    ok = Authed(rpc.ShoulderStub(make_channel(d, "mtls", pki)), TOKENS["observer"])
    assert ok.GetInfo(pb.GetInfoRequest()).caller_role == pb.ROLE_OBSERVER


def test_without_a_tokens_file_local_clients_are_operators(daemon, stubs):
    pb, rpc = stubs
    info = rpc.ShoulderStub(grpc.insecure_channel(daemon.target)).GetInfo(pb.GetInfoRequest())
    assert info.caller_role == pb.ROLE_OPERATOR


def test_binding_rules_and_bad_flags(start_daemon, pki, tokens_file, tmp_path):
    def refused(args, needle):
        d = start_daemon(args=args, expect_fail=True)
        rc = d.proc.wait(timeout=60)
        err = d.proc.stderr.read()
        assert rc == 2 and needle in err, (rc, err)
        return err

    # A non-loopback address needs TLS and tokens.
    err = refused(["--listen", "0.0.0.0:0"], "--listen = 0.0.0.0:0")
    assert "TLS" in err and "tokens" in err and "--insecure" in err
    refused(["--listen", "0.0.0.0:0", "--tokens", str(tokens_file)], "missing: TLS")
    refused(["--tls-cert", str(pki / "server.pem")], "--tls-key")
    refused(["--tls-client-ca", str(pki / "ca.pem")], "--tls-client-ca")
    bad = tmp_path / "bad-tokens.yaml"
    bad.write_text("tokens:\n  - {name: x, role: wizard, token: \"0123456789abcdef\"}\n")
    refused(["--tokens", str(bad)], "tokens[0].role = wizard")
    # --insecure binds it anyway, and says so.
    d = start_daemon(args=["--listen", "0.0.0.0:0", "--insecure"])
    assert d.target.startswith("0.0.0.0:")
    assert d.stop() == 0
