"""A scanclean-server process for the integration tests: started on a free loopback port over
a data directory, waited for until it has written its port file, and stopped with SIGTERM or
killed with SIGKILL (the crash the store must survive)."""

import os
import signal
import socket
import subprocess
import time
import urllib.request


def free_port():
    """A loopback port nothing listens on now (for a flag that needs a port number)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scrape(port):
    """The samples of a metrics endpoint (--metrics-listen): {name{labels}: value}."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=30) as r:
        text = r.read().decode()
    samples = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.rsplit(" ", 1)
            samples[name] = float(value)
    return samples


class ServerProcess:
    def __init__(self, binary, data_dir, tmp, name="server", log_level="warn", extra=()):
        self.port_file = os.path.join(tmp, f"port-{name}")
        if os.path.exists(self.port_file):
            os.remove(self.port_file)
        self.process = subprocess.Popen(
            [binary, "--listen", "127.0.0.1:0", "--port-file", self.port_file,
             "--data-dir", data_dir, "--log-level", log_level, *extra])
        deadline = time.time() + 60
        while not os.path.exists(self.port_file):
            if self.process.poll() is not None or time.time() > deadline:
                raise RuntimeError("the server did not start")
            time.sleep(0.02)
        with open(self.port_file) as f:
            self.port = int(f.read().strip())

    def stop(self):
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(timeout=60)

    def kill(self):
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=30)
