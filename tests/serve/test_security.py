"""Tokens: none, wrong, another cell's, an unknown id; token files that the service refuses."""

from __future__ import annotations

import pytest
from serve_helpers import TOKEN, auth, free_port, start_server, token_file

from binpick.serve.security import TokenFileError, read_token_file


def test_auth_cases(make_client):
    c = make_client()
    a = c.post("/cells", json={"policy": "naive"}, headers=auth()).json()
    b = c.post("/cells", json={"policy": "naive"}, headers=auth()).json()
    assert a["id"] != b["id"] and len(a["id"]) >= 32 and a["token"] != b["token"]
    for path in ("/cells", f"/cells/{a['id']}", "/metrics", "/openapi.json"):
        r = c.get(path)
        assert r.status_code == 401 and r.json()["error"] == "missing token", path
        assert r.headers["www-authenticate"] == "Bearer"
        r = c.get(path, headers=auth("not-the-token-at-all-0000"))
        assert r.status_code == 401 and r.json()["error"] == "wrong token", path
    assert c.get("/cells", headers={"Authorization": f"Basic {TOKEN}"}).status_code == 401
    # a cell's token reaches its own cell, and no other, and no operator endpoint
    assert c.get(f"/cells/{a['id']}", headers=auth(a["token"])).status_code == 200
    r = c.get(f"/cells/{b['id']}", headers=auth(a["token"]))
    assert r.status_code == 403 and r.json()["error"] == "forbidden"
    assert c.post(f"/cells/{b['id']}/plan", headers=auth(a["token"])).status_code == 403
    assert c.delete(f"/cells/{b['id']}", headers=auth(a["token"])).status_code == 403
    assert c.get("/cells", headers=auth(a["token"])).status_code == 403
    assert c.post("/cells", json={}, headers=auth(a["token"])).status_code == 403
    # an unknown id is 404 (for the operator); the health check needs no token and tells nothing
    r = c.get("/cells/c0123456789abcdef0123456789abcdef", headers=auth())
    assert r.status_code == 404 and r.json() == {"error": "unknown cell", "detail": "no cell with this id"}
    assert c.get("/health").json()["status"] == "ok"
    # tokens are not stored in clear
    files = (c.app.state.service.root / a["id"] / "cell.json").read_text()
    assert a["token"] not in files and TOKEN not in files


def test_token_file_checks(tmp_path):
    assert read_token_file(token_file(tmp_path)) == TOKEN
    for mode in (0o644, 0o640, 0o604):
        with pytest.raises(TokenFileError, match="readable or writable by others"):
            read_token_file(token_file(tmp_path, mode))
    with pytest.raises(TokenFileError, match="not found"):
        read_token_file(tmp_path / "none")
    short = tmp_path / "short"
    short.write_text("abc")
    short.chmod(0o600)
    with pytest.raises(TokenFileError, match="at least 16"):
        read_token_file(short)


def test_the_service_refuses_to_start_on_a_world_readable_or_missing_token_file(tmp_path, run_cli):
    tf = token_file(tmp_path, 0o644)
    r = run_cli("serve", "--state-dir", str(tmp_path / "s"), "--token-file", str(tf), "--port",
                str(free_port()), timeout=120)
    assert r.returncode == 2 and "readable or writable by others" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("serve", "--state-dir", str(tmp_path / "s"), timeout=120)
    assert r.returncode == 2 and "token file" in r.stderr and "not found" in r.stderr
    r = run_cli("serve", "--state-dir", str(tmp_path / "s"), "--port", "0", timeout=120)
    assert r.returncode == 2 and "--port" in r.stderr


def test_binds_to_localhost_by_default(tmp_path, servers):
    port = free_port()
    tf = token_file(tmp_path)
    proc = start_server(tmp_path / "s", port, "--token-file", str(tf))
    servers.append(proc)
    assert proc.poll() is None
    import psutil

    conns = [c for c in psutil.Process(proc.pid).net_connections("tcp") if c.status == "LISTEN"]
    assert conns and all(c.laddr.ip == "127.0.0.1" for c in conns)


def test_tls(tmp_path, servers):
    import shutil
    import subprocess

    import httpx

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj",
                    "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1", "-keyout", str(key), "-out",
                    str(cert)], check=True, capture_output=True)
    port = free_port()
    proc = start_server(tmp_path / "s", port, "--token-file", str(token_file(tmp_path)), "--ssl-certfile",
                        str(cert), "--ssl-keyfile", str(key))
    servers.append(proc)
    assert proc.poll() is None
    assert httpx.get(f"https://127.0.0.1:{port}/health", verify=str(cert)).json()["status"] == "ok"
    with pytest.raises(httpx.HTTPError):
        httpx.get(f"http://127.0.0.1:{port}/health", timeout=5)  # no plain HTTP beside it


def test_plain_http_warning():
    from binpick.serve.security import plain_http_warning

    for host in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        assert plain_http_warning(host) is None, host
    for host in ("0.0.0.0", "192.168.1.5", "::", "cell-pc.local"):
        assert "plain HTTP" in (plain_http_warning(host) or ""), host
