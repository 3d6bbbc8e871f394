"""Typed, validated settings of the MQTT bridge, from a URL or from the command line.

    cfg = MqttConfig.from_url("mqtts://gcs:secret@broker.lan", swarm_name="demo",
                              ca_file="ca.pem", telemetry_rate_hz=2.0)
    cfg.topics.telemetry(3)        # 'gcs-swarm/demo/vehicle/3/telemetry'

The command line gets the same settings from :func:`add_mqtt_arguments` and
:meth:`MqttConfig.from_args`. Every error is a :class:`~gcs_swarm.errors.MqttConfigError` that
names the setting and the bad value; the password never appears in messages or ``repr``.
"""

from __future__ import annotations

import argparse
import os
import secrets
import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)

from ..errors import MqttConfigError

__all__ = ["PASSWORD_ENV", "MqttConfig", "Topics", "add_mqtt_arguments"]

#: Environment variable read for the broker password when the URL and ``--mqtt-password`` have
#: none (keeps it out of ``ps`` and shell history).
PASSWORD_ENV = "GCS_SWARM_MQTT_PASSWORD"

_SCHEMES = {"mqtt": (False, 1883), "tcp": (False, 1883), "mqtts": (True, 8883), "ssl": (True, 8883)}
_TOPIC_FORBIDDEN = ("+", "#", "\x00")


@dataclass(frozen=True)
class Topics:
    """The bridge's topic names, all under one prefix that ends with ``/``."""

    prefix: str

    @property
    def status(self) -> str:
        """Retained ``online``/``offline`` status (with a last will)."""
        return self.prefix + "status"

    @property
    def swarm(self) -> str:
        """Swarm state: stage, progress, per-group error, minimum separation."""
        return self.prefix + "swarm"

    @property
    def event(self) -> str:
        """Events: stage start/end, vehicle lost/rejoined, failsafe, mission end."""
        return self.prefix + "event"

    @property
    def cmd(self) -> str:
        """Commands to the swarm (subscribed by the bridge)."""
        return self.prefix + "cmd"

    @property
    def cmd_ack(self) -> str:
        """The answer to each command, with the request's id."""
        return self.prefix + "cmd/ack"

    def telemetry(self, uav: int) -> str:
        """Telemetry of vehicle ``uav`` (swarm index, not MAVLink sysid)."""
        return f"{self.prefix}vehicle/{uav}/telemetry"

    @property
    def all_telemetry(self) -> str:
        """Wildcard filter matching every vehicle's telemetry."""
        return self.prefix + "vehicle/+/telemetry"


def _check_topic_part(text: str) -> None:
    bad = [c for c in _TOPIC_FORBIDDEN if c in text]
    if bad:
        raise ValueError(f"must not contain the MQTT wildcard/NUL characters {bad!r}")
    if text.startswith("$"):
        raise ValueError("must not start with '$' (reserved for broker topics)")


class MqttConfig(BaseModel):
    """Settings of one :class:`~gcs_swarm.mqtt.MqttBridge`.

    Build it with :meth:`from_url` or :meth:`from_args`; direct construction validates the same
    way but raises pydantic's ``ValidationError``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field(title="Broker host name or address", min_length=1)
    port: int = Field(1883, title="Broker TCP port", ge=1, le=65535)
    username: str | None = Field(None, title="User name for the broker")
    password: SecretStr | None = Field(None, title="Password for the broker (never printed)")
    tls: bool = Field(False, title="Connect with TLS (mqtts://)")
    ca_file: Path | None = Field(None, title="CA certificate (PEM) that signed the broker's certificate")
    cert_file: Path | None = Field(None, title="Client certificate (PEM), for brokers that require one")
    key_file: Path | None = Field(None, title="Client private key (PEM) matching cert_file")
    tls_insecure: bool = Field(False, title="Skip the broker host name check (self-signed test brokers)")
    client_id: str = Field(default_factory=lambda: f"gcs-swarm-{secrets.token_hex(4)}",
                           title="MQTT client identifier (unique per broker)", min_length=1)
    swarm_name: str = Field("swarm", title="Swarm name, used in the default prefix", min_length=1)
    prefix: str | None = Field(None, title="Topic prefix (default gcs-swarm/<swarm_name>/)")
    telemetry_rate_hz: float = Field(2.0, title="Per-vehicle telemetry and swarm-state rate [Hz]",
                                     gt=0.0, le=100.0)
    keepalive_s: int = Field(10, title="MQTT keep-alive [s]; a dead broker is noticed in ~1.5x this",
                             ge=1, le=3600)
    reconnect_min_s: float = Field(0.5, title="First reconnect delay [s] (doubles up to reconnect_max_s)",
                                   gt=0.0)
    reconnect_max_s: float = Field(10.0, title="Longest reconnect delay [s]", gt=0.0)
    telemetry_queue: int = Field(20_000, title="Telemetry messages held while the broker is slow; "
                                 "the oldest are dropped beyond this", ge=1)
    reliable_queue: int = Field(10_000, title="Events and acks held while the broker is away", ge=1)
    command_queue: int = Field(100, title="Commands received but not yet taken by the ground station",
                               ge=1)
    close_timeout_s: float = Field(2.0, title="Time given on exit to flush events and publish offline [s]",
                                   ge=0.0)

    @field_validator("swarm_name")
    @classmethod
    def _check_swarm_name(cls, v: str) -> str:
        _check_topic_part(v)
        if "/" in v:
            raise ValueError("must not contain '/' (it is one topic level)")
        return v

    @field_validator("prefix")
    @classmethod
    def _check_prefix(cls, v: str | None) -> str | None:
        if v is not None:
            _check_topic_part(v)
        return v

    @field_validator("ca_file", "cert_file", "key_file")
    @classmethod
    def _check_file(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError("no such file")
        return v

    @model_validator(mode="after")
    def _check(self) -> MqttConfig:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError(f"reconnect_max_s ({self.reconnect_max_s}) must be >= reconnect_min_s "
                             f"({self.reconnect_min_s})")
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("cert_file and key_file go together (a client certificate needs its key)")
        if (self.ca_file or self.cert_file or self.tls_insecure) and not self.tls:
            raise ValueError("ca_file/cert_file/tls_insecure need tls=True (use mqtts:// or --mqtt-tls)")
        return self

    # -- derived ------------------------------------------------------------------------------

    @property
    def topics(self) -> Topics:
        """Topic names under :attr:`prefix` (``gcs-swarm/<swarm_name>/`` by default)."""
        prefix = self.prefix if self.prefix is not None else f"gcs-swarm/{self.swarm_name}/"
        if prefix and not prefix.endswith("/"):
            prefix += "/"
        return Topics(prefix)

    @property
    def url(self) -> str:
        """The broker as a URL without credentials (for logs and the status topic)."""
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"

    def ssl_context(self) -> ssl.SSLContext | None:
        """The TLS context (``None`` without TLS); loads the certificate files."""
        if not self.tls:
            return None
        try:
            ctx = ssl.create_default_context(cafile=str(self.ca_file) if self.ca_file else None)
            if self.cert_file is not None:
                ctx.load_cert_chain(str(self.cert_file), str(self.key_file))
        except (ssl.SSLError, OSError) as e:
            raise MqttConfigError(f"cannot load TLS files: {e}", field="tls") from None
        if self.tls_insecure:
            ctx.check_hostname = False
        return ctx

    # -- constructors -------------------------------------------------------------------------

    @classmethod
    def from_url(cls, url: str, **settings: Any) -> MqttConfig:
        """Settings from ``mqtt://[user[:password]@]host[:port]`` (``mqtts://`` for TLS).

        Parameters
        ----------
        url : str
            Broker URL. Schemes ``mqtt``/``tcp`` (default port 1883) and ``mqtts``/``ssl``
            (TLS, default port 8883). User and password are percent-decoded.
        **settings
            Any other :class:`MqttConfig` field (``swarm_name``, ``prefix``,
            ``telemetry_rate_hz``, ``ca_file``, ...). ``username``/``password`` given here
            override the URL's; a ``None`` value means "not given".

        Raises
        ------
        MqttConfigError
            Naming the setting and the bad value.
        """
        fields = _parse_url(url)
        fields.update({k: v for k, v in settings.items() if v is not None})
        return cls.validated(**fields)

    @classmethod
    def validated(cls, **fields: Any) -> MqttConfig:
        """Construct, turning pydantic's errors into one :class:`MqttConfigError`."""
        unknown = sorted(set(fields) - set(cls.model_fields))
        if unknown:
            raise MqttConfigError(f"unknown setting(s) {unknown} (known: {sorted(cls.model_fields)})",
                                  field=unknown[0])
        try:
            return cls(**fields)
        except ValidationError as e:
            err = e.errors()[0]
            field = ".".join(str(p) for p in err["loc"]) or "config"
            value = err.get("input")
            if field == "password":
                value = "***"
            msg = err["msg"].removeprefix("Value error, ")
            shown = "" if field == "config" else f" (got {value!r})"
            raise MqttConfigError(f"{msg}{shown}", field=field, value=value) from None

    @classmethod
    def from_args(cls, args: argparse.Namespace, *, swarm_name: str | None = None) -> MqttConfig | None:
        """Settings from the options :func:`add_mqtt_arguments` added; ``None`` without ``--mqtt``.

        Parameters
        ----------
        args : argparse.Namespace
            Parsed arguments.
        swarm_name : str, optional
            The swarm's name (usually the mission's), used when ``--mqtt-swarm-name`` is absent.
        """
        url = getattr(args, "mqtt", None)
        if url is None:
            return None
        password = args.mqtt_password
        if password is None and args.mqtt_username is not None:
            password = os.environ.get(PASSWORD_ENV)
        rate = args.mqtt_rate
        return cls.from_url(
            url,
            username=args.mqtt_username,
            password=password,
            tls=True if args.mqtt_tls else None,
            ca_file=args.mqtt_ca,
            cert_file=args.mqtt_cert,
            key_file=args.mqtt_key,
            tls_insecure=True if args.mqtt_insecure else None,
            client_id=args.mqtt_client_id,
            swarm_name=args.mqtt_swarm_name or swarm_name,
            prefix=args.mqtt_prefix,
            telemetry_rate_hz=rate,
        )


def _parse_url(url: str) -> dict[str, Any]:
    if not isinstance(url, str) or not url.strip():
        raise MqttConfigError("empty broker URL (expected mqtt://HOST[:PORT])", field="url", value=url)
    if "://" not in url:
        raise MqttConfigError(f"{url!r} has no scheme (expected mqtt://HOST[:PORT] or mqtts://...)",
                              field="url", value=url)
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in _SCHEMES:
        raise MqttConfigError(f"unsupported scheme {parts.scheme!r} in {_redact(url)!r} "
                              f"(expected one of {sorted(_SCHEMES)})", field="url", value=_redact(url))
    tls, default_port = _SCHEMES[scheme]
    if not parts.hostname:
        raise MqttConfigError(f"no host in {_redact(url)!r}", field="url", value=_redact(url))
    try:
        port = parts.port
    except ValueError:
        raise MqttConfigError(f"bad port in {_redact(url)!r} (expected 1..65535)", field="url",
                              value=_redact(url)) from None
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise MqttConfigError(f"unexpected path/query {parts.path + parts.query!r} in {_redact(url)!r} "
                              "(set the topic prefix with prefix= / --mqtt-prefix)",
                              field="url", value=_redact(url))
    fields: dict[str, Any] = {"host": parts.hostname, "port": port or default_port, "tls": tls}
    if parts.username:
        fields["username"] = unquote(parts.username)
    if parts.password is not None:
        fields["password"] = unquote(parts.password)
    return fields


def _redact(url: str) -> str:
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(":" + parts.password + "@", ":***@", 1)
    return parts._replace(netloc=netloc).geturl()


def add_mqtt_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--mqtt*`` options (an argument group) to ``parser``.

    Read them back with :meth:`MqttConfig.from_args`. Without ``--mqtt`` no bridge is wanted.
    """
    g = parser.add_argument_group("MQTT bridge", "publish telemetry/state/events and take commands "
                                  "over MQTT (topics under gcs-swarm/<swarm>/ by default)")
    g.add_argument("--mqtt", metavar="URL", default=None,
                   help="broker URL: mqtt://[USER[:PASS]@]HOST[:PORT] or mqtts://... for TLS")
    g.add_argument("--mqtt-username", metavar="USER", default=None, help="broker user name")
    g.add_argument("--mqtt-password", metavar="PASS", default=None,
                   help=f"broker password (visible in ps; prefer ${PASSWORD_ENV})")
    g.add_argument("--mqtt-tls", action="store_true", help="use TLS (implied by mqtts://)")
    g.add_argument("--mqtt-ca", metavar="FILE", default=None, help="CA certificate (PEM) of the broker")
    g.add_argument("--mqtt-cert", metavar="FILE", default=None, help="client certificate (PEM)")
    g.add_argument("--mqtt-key", metavar="FILE", default=None, help="client private key (PEM)")
    g.add_argument("--mqtt-insecure", action="store_true",
                   help="do not check the broker's host name against its certificate")
    g.add_argument("--mqtt-client-id", metavar="ID", default=None, help="MQTT client id (default random)")
    g.add_argument("--mqtt-swarm-name", metavar="NAME", default=None,
                   help="swarm name in the default prefix (default: the mission's name)")
    g.add_argument("--mqtt-prefix", metavar="PREFIX", default=None,
                   help="topic prefix (default gcs-swarm/<swarm name>/)")
    g.add_argument("--mqtt-rate", metavar="HZ", type=float, default=None,
                   help="telemetry and swarm-state rate [Hz] (default 2)")
