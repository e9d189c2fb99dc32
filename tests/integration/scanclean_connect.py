"""Channels to a scanclean-server from Python (docs/security.md).

    channel = scanclean_connect.connect("127.0.0.1:50051")                      # loopback
    channel = scanclean_connect.connect("scan.example.org:50051", token="...",
                                        tls_ca="ca.pem")                         # TLS + token

Arguments left as None come from the environment like the C++ client and the command line
(an empty string means none):
SCANCLEAN_TOKEN, SCANCLEAN_TLS_CA, SCANCLEAN_TLS_CERT, SCANCLEAN_TLS_KEY,
SCANCLEAN_TLS_SERVER_NAME. With a CA the channel is TLS and the token travels as gRPC call
credentials ("authorization: Bearer TOKEN"); without one it is plaintext, and a token is then
sent only to a loopback address (an interceptor adds the header), never across the network in
the clear.
"""

import ipaddress
import os

import grpc

MAX_MESSAGE = 64 << 20


def is_loopback(target):
    """True for HOST:PORT targets that only reach this machine (parsed, never prefix-matched)."""
    if target.startswith("unix:") or target.startswith("unix-abstract:"):
        return True
    if target.startswith("["):
        host = target[1:target.find("]")] if "]" in target else ""
    else:
        host = target.rsplit(":", 1)[0] if ":" in target else ""
    if host.lower() == "localhost":
        return True
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return False  # a host name other than localhost
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address.is_loopback


class _TokenInterceptor(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor,
                        grpc.StreamUnaryClientInterceptor, grpc.StreamStreamClientInterceptor):
    """Adds the bearer token to every call of a plaintext loopback channel."""

    def __init__(self, token):
        self._header = ("authorization", "Bearer " + token)

    def _details(self, details):
        return _Details(details, list(details.metadata or []) + [self._header])

    def intercept_unary_unary(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_unary_stream(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_stream_unary(self, continuation, details, requests):
        return continuation(self._details(details), requests)

    def intercept_stream_stream(self, continuation, details, requests):
        return continuation(self._details(details), requests)


class _Details(grpc.ClientCallDetails):
    def __init__(self, details, metadata):
        self.method = details.method
        self.timeout = details.timeout
        self.metadata = metadata
        self.credentials = details.credentials
        self.wait_for_ready = getattr(details, "wait_for_ready", None)
        self.compression = getattr(details, "compression", None)


def _read(path):
    with open(path, "rb") as f:
        return f.read()


def connect(target, token=None, tls_ca=None, tls_cert=None, tls_key=None, server_name=None):
    env = os.environ.get
    token = token if token is not None else env("SCANCLEAN_TOKEN") or None
    tls_ca = tls_ca if tls_ca is not None else env("SCANCLEAN_TLS_CA") or None
    tls_cert = tls_cert if tls_cert is not None else env("SCANCLEAN_TLS_CERT") or None
    tls_key = tls_key if tls_key is not None else env("SCANCLEAN_TLS_KEY") or None
    server_name = server_name if server_name is not None else env("SCANCLEAN_TLS_SERVER_NAME")
    # An empty argument means "none" (and keeps the environment out).
    token, tls_ca, tls_cert, tls_key = (v or None for v in (token, tls_ca, tls_cert, tls_key))
    options = [("grpc.max_receive_message_length", MAX_MESSAGE),
               ("grpc.max_send_message_length", MAX_MESSAGE)]
    if tls_ca is None:
        if tls_cert is not None:
            raise ValueError("a client certificate needs TLS: give the server's CA (tls_ca)")
        channel = grpc.insecure_channel(target, options=options)
        if token is None:
            return channel
        if not is_loopback(target):
            raise ValueError("refusing to send a token to %s without TLS: give the server's CA "
                             "(tls_ca, SCANCLEAN_TLS_CA)" % target)
        return grpc.intercept_channel(channel, _TokenInterceptor(token))
    credentials = grpc.ssl_channel_credentials(
        root_certificates=_read(tls_ca),
        private_key=_read(tls_key) if tls_key else None,
        certificate_chain=_read(tls_cert) if tls_cert else None)
    if token is not None:
        credentials = grpc.composite_channel_credentials(
            credentials, grpc.access_token_call_credentials(token))
    if server_name:
        options.append(("grpc.ssl_target_name_override", server_name))
    return grpc.secure_channel(target, credentials, options=options)
