#!/usr/bin/python3
"""The real scanclean-server binary with TLS and tokens, from Python and the command line.

Certificates are made here with the openssl command (a CA and a server certificate for
127.0.0.1, EC P-256, one day). Checks: listen addresses that are not loopback are refused
without TLS and tokens (parsed, so 127.0.0.1.nip.io is not loopback) unless --insecure; bad
TLS or token flags stop the server with exit status 2; over TLS every role does what it may and
is refused what it may not; health answers without a token; SIGHUP re-reads the tokens file, a
broken file keeps the previous tokens and the log says why; the command line reaches the
server with --tls-ca and a token from SCANCLEAN_TOKEN.

Exit status: 0 pass, 1 fail.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

VIEWER = "viewer-token-0123456789"
EDITOR = "editor-token-0123456789"
ADMIN = "admin-token-0123456789"


def parse_args():
    p = argparse.ArgumentParser()
    p.add_argument("--server", required=True, help="path of the scanclean-server binary")
    p.add_argument("--scanclean", required=True, help="path of the scanclean command line")
    p.add_argument("--stubs", required=True, help="directory with the generated Python stubs")
    return p.parse_args()


def make_certs(d):
    def run(*cmd):
        subprocess.run(cmd, cwd=d, check=True, capture_output=True, timeout=60)
    key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    run("openssl", "req", "-x509", *key, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1",
        "-subj", "/CN=scanclean-test-ca")
    run("openssl", "req", *key, "-keyout", "server.key", "-out", "server.csr",
        "-subj", "/CN=127.0.0.1")
    with open(os.path.join(d, "server.ext"), "w") as f:
        f.write("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run("openssl", "x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-days", "1", "-out", "server.pem", "-extfile", "server.ext")
    return {k: os.path.join(d, v) for k, v in
            {"ca": "ca.pem", "cert": "server.pem", "key": "server.key"}.items()}


def write_tokens(path, text):
    with open(path, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


class Server:
    def __init__(self, binary, tmp, *flags):
        self.port_file = os.path.join(tmp, "port")
        if os.path.exists(self.port_file):
            os.remove(self.port_file)
        self.log_path = os.path.join(tmp, "server.log")
        self.log = open(self.log_path, "w")
        self.proc = subprocess.Popen([binary, "--port-file", self.port_file, *flags],
                                     stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.time() + 60
        while not os.path.exists(self.port_file):
            if self.proc.poll() is not None or time.time() > deadline:
                raise RuntimeError("the server did not start: " + self.log_text())
            time.sleep(0.05)
        with open(self.port_file) as f:
            self.port = int(f.read().strip())

    def log_text(self):
        if not self.log.closed:
            self.log.flush()
        with open(self.log_path) as f:
            return f.read()

    def wait_for_log(self, text, timeout=30):
        deadline = time.time() + timeout
        while time.time() < deadline:
            if text in self.log_text():
                return True
            time.sleep(0.05)
        return False

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout=60)
        self.log.close()
        return code


def main():
    args = parse_args()
    sys.path.insert(0, args.stubs)
    import grpc  # noqa: E402
    import scanclean_connect  # noqa: E402
    from scanclean.v1 import scanclean_pb2 as pb  # noqa: E402
    from scanclean.v1 import scanclean_pb2_grpc as pb_grpc  # noqa: E402

    failures = []

    def check(cond, what):
        if not cond:
            failures.append(what)
            print("FAIL:", what)

    def code_of(fn):
        try:
            fn()
            return grpc.StatusCode.OK
        except grpc.RpcError as e:
            return e.code()

    with tempfile.TemporaryDirectory() as tmp:
        certs = make_certs(tmp)
        tokens = os.path.join(tmp, "tokens")
        write_tokens(tokens, "# roles\n%s viewer vera\n%s editor alice\n%s admin root\n"
                     % (VIEWER, EDITOR, ADMIN))
        tls = ["--tls-cert", certs["cert"], "--tls-key", certs["key"]]

        # Refusals at start (exit status 2, a message naming the way out).
        def refused(*flags):
            p = subprocess.run([args.server, *flags], capture_output=True, text=True, timeout=60)
            return p.returncode, p.stderr
        for listen in ["0.0.0.0:0", "[::]:0", ":0", "127.0.0.1.nip.io:0", "localhost.example:0"]:
            code, err = refused("--listen", listen)
            check(code == 2 and "--insecure" in err and "loopback" in err,
                  f"listen {listen} without TLS and tokens refused (exit {code}: {err.strip()})")
        code, err = refused("--listen", "0.0.0.0:0", *tls)
        check(code == 2 and "tokens" in err, f"TLS without tokens off loopback refused ({code})")
        code, err = refused("--listen", "0.0.0.0:0", "--tokens", tokens)
        check(code == 2, f"tokens without TLS off loopback refused ({code})")
        code, err = refused("--tls-cert", certs["cert"])
        check(code == 2 and "--tls-key" in err, f"--tls-cert without --tls-key refused ({code})")
        code, err = refused("--tls-client-ca", certs["ca"])
        check(code == 2, f"--tls-client-ca without a certificate refused ({code})")
        bad = os.path.join(tmp, "bad-tokens")
        write_tokens(bad, "%s viewer vera\nshort editor alice\n" % VIEWER)
        code, err = refused("--tokens", bad)
        check(code == 2 and "line 2" in err and VIEWER not in err,
              f"a bad tokens file refused naming the line, not the token ({code}: {err.strip()})")

        # --insecure lets a non-loopback listen through, with a warning.
        s = Server(args.server, tmp, "--listen", "0.0.0.0:0", "--insecure")
        check(s.wait_for_log("without TLS"), "--insecure warns")
        check(s.stop() == 0, "insecure server stopped cleanly")
        # TLS and tokens: a non-loopback listen is allowed.
        s = Server(args.server, tmp, "--listen", "0.0.0.0:0", *tls, "--tokens", tokens)
        check(s.stop() == 0, "TLS + tokens on 0.0.0.0 starts and stops")

        # The roles over TLS on loopback.
        s = Server(args.server, tmp, "--listen", "127.0.0.1:0", *tls, "--tokens", tokens)
        target = f"127.0.0.1:{s.port}"
        try:
            def stub(token):
                return pb_grpc.ScanCleanStub(
                    scanclean_connect.connect(target, token=token, tls_ca=certs["ca"]))
            viewer, editor, admin = stub(VIEWER), stub(EDITOR), stub(ADMIN)
            anonymous = stub("")

            health = scanclean_connect.connect(target, token="", tls_ca=certs["ca"]).unary_unary(
                "/grpc.health.v1.Health/Check", request_serializer=lambda b: b,
                response_deserializer=lambda b: b)
            check(health(b"", timeout=30) == b"\x08\x01", "health answers SERVING without a token")

            check(code_of(lambda: anonymous.ListSessions(pb.ListSessionsRequest(), timeout=30))
                  == grpc.StatusCode.UNAUTHENTICATED, "no token: UNAUTHENTICATED")
            wrong = stub("wrong-token-0123456789")
            check(code_of(lambda: wrong.ListSessions(pb.ListSessionsRequest(), timeout=30))
                  == grpc.StatusCode.UNAUTHENTICATED, "wrong token: UNAUTHENTICATED")
            plaintext = pb_grpc.ScanCleanStub(grpc.insecure_channel(target))
            check(code_of(lambda: plaintext.ListSessions(pb.ListSessionsRequest(), timeout=30))
                  == grpc.StatusCode.UNAVAILABLE, "a plaintext client cannot talk to a TLS port")

            sample = pb.SampleScan(points=2000, seed=3)
            check(code_of(lambda: viewer.CreateSession(
                pb.CreateSessionRequest(name="v", sample=sample), timeout=60))
                == grpc.StatusCode.PERMISSION_DENIED, "viewer cannot create")
            info = editor.CreateSession(pb.CreateSessionRequest(name="team", sample=sample),
                                        timeout=60)
            r = editor.Apply(pb.ToolRequest(session=info.id, tool="radii"), timeout=60)
            check(r.version == 1, f"editor applies a tool (version {r.version})")
            check(len(viewer.ListSessions(pb.ListSessionsRequest(), timeout=30).sessions) == 1,
                  "viewer lists")
            check(code_of(lambda: viewer.Apply(pb.ToolRequest(session=info.id, tool="radii"),
                                               timeout=30))
                  == grpc.StatusCode.PERMISSION_DENIED, "viewer cannot apply")
            check(code_of(lambda: editor.DeleteSession(pb.DeleteSessionRequest(session=info.id),
                                                       timeout=30))
                  == grpc.StatusCode.PERMISSION_DENIED, "editor cannot delete")
            check(code_of(lambda: editor.Select(pb.SelectRequest(
                session=info.id, client="root/x", op=pb.SELECT_OP_CLEAR), timeout=30))
                == grpc.StatusCode.PERMISSION_DENIED, "editor cannot act as another identity")

            # The command line: --tls-ca and the token from the environment.
            cli_env = dict(os.environ, SCANCLEAN_TOKEN=EDITOR)
            cli = [args.scanclean, "--json", "--server", target, "--tls-ca", certs["ca"]]
            p = subprocess.run(cli + ["info", "team"], capture_output=True, text=True,
                               env=cli_env, timeout=120)
            check(p.returncode == 0 and json.loads(p.stdout)["points"] == 2000,
                  f"CLI info over TLS with SCANCLEAN_TOKEN ({p.returncode}: {p.stderr.strip()})")
            p = subprocess.run(cli + ["--token", VIEWER, "radii", "team"], capture_output=True,
                               text=True, env=cli_env, timeout=120)
            err = json.loads(p.stdout.splitlines()[0])["error"] if p.stdout.strip() else {}
            check(p.returncode != 0 and err.get("code") == "PERMISSION_DENIED",
                  f"CLI --token overrides the environment (viewer refused): {p.stdout.strip()}")
            no_token = {k: v for k, v in os.environ.items() if k != "SCANCLEAN_TOKEN"}
            p = subprocess.run(cli + ["sessions"], capture_output=True, text=True, env=no_token,
                               timeout=120)
            err = json.loads(p.stdout.splitlines()[0])["error"] if p.stdout.strip() else {}
            check(p.returncode != 0 and err.get("code") == "UNAUTHENTICATED",
                  f"CLI without a token: UNAUTHENTICATED ({p.stdout.strip()})")
            p = subprocess.run([args.scanclean, "--json", "--server", "10.1.2.3:50051",
                                "--token", EDITOR, "sessions"], capture_output=True, text=True,
                               env=no_token, timeout=120)
            check(p.returncode != 0 and "without TLS" in p.stderr,
                  f"CLI refuses to send a token in the clear ({p.stderr.strip()})")

            # SIGHUP with a broken file: the old tokens stay, the log says why.
            write_tokens(tokens, "%s viewer vera\n%s editorr alice\n" % (VIEWER, EDITOR))
            s.proc.send_signal(signal.SIGHUP)
            check(s.wait_for_log("keeping the previous tokens"), "a broken file is reported")
            check("line 2" in s.log_text() and EDITOR not in s.log_text(),
                  "the report names the line and not the token")
            check(code_of(lambda: editor.Apply(pb.ToolRequest(session=info.id, tool="radii"),
                                               timeout=30)) == grpc.StatusCode.OK,
                  "the editor token still works after a broken reload")
            # SIGHUP with a good file: alice is revoked, vera promoted.
            write_tokens(tokens, "%s editor vera\n%s admin root\n" % (VIEWER, ADMIN))
            s.proc.send_signal(signal.SIGHUP)
            check(s.wait_for_log("tokens read again"), "the new file is read")
            check(code_of(lambda: editor.Apply(pb.ToolRequest(session=info.id, tool="radii"),
                                               timeout=30)) == grpc.StatusCode.UNAUTHENTICATED,
                  "a revoked token is refused")
            r = viewer.Apply(pb.ToolRequest(session=info.id, tool="radii"), timeout=30)
            check(r.version == 3, f"a promoted token edits (version {r.version})")
            admin.DeleteSession(pb.DeleteSessionRequest(session=info.id), timeout=30)
            check(len(admin.ListSessions(pb.ListSessionsRequest(), timeout=30).sessions) == 0,
                  "admin deletes")
        finally:
            check(s.stop() == 0, "server stopped cleanly")
        check("token-0123456789" not in s.log_text(), "no token in the server log")

    if failures:
        print(f"{len(failures)} check(s) failed")
        return 1
    print("ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
