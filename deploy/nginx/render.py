"""Render the nginx configuration of the IODA platform from ``ioda.conf.template`` (this folder).

One renderer for every way the proxy runs, so there is one configuration to get right:

- docker compose: the ``proxy-config`` service runs it at every start and the nginx container reads the result;
- the tests: nginx as a plain process in front of several ``ioda serve`` (``--main`` adds a stand-alone nginx.conf);
- by hand, for Debian's nginx in front of instances on one host::

    python deploy/nginx/render.py --upstream 127.0.0.1:8001 --upstream 127.0.0.1:8002 \\
        --server-name study.example.org --tls-certificate /etc/letsencrypt/live/study.example.org/fullchain.pem \\
        --tls-certificate-key /etc/letsencrypt/live/study.example.org/privkey.pem --out-dir /etc/nginx/conf.d

Each option falls back to an environment variable (``IODA_PROXY_UPSTREAMS``, comma-separated, ``IODA_PROXY_LISTEN``,
``IODA_PROXY_TLS_LISTEN``, ``IODA_SERVER_NAME``, ``IODA_TLS_CERTIFICATE``, ``IODA_TLS_CERTIFICATE_KEY``); TLS is on when
a certificate is given. Bad input ends with one line on stderr and exit code 2. Standard library only.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

HERE = Path(__file__).resolve().parent
TEMPLATE = HERE / "ioda.conf.template"
PAUSED_PAGE = HERE.parents[1] / "frontend_assets" / "pages" / "paused.html"
"""The page nginx answers with while no instance does; the app shows the same one while its database is down."""
SITE_FILE = "ioda.conf"
EXIT_USAGE = 2

# Values end up inside nginx directives: anything that could close one (`;`, braces, quotes, whitespace) is refused
# rather than escaped, so a typo in .env fails here with its name instead of as an nginx syntax error.
_UPSTREAM = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.-]*):\d{1,5}$")
_LISTEN = re.compile(r"^((\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):)?\d{1,5}$")
_SERVER_NAME = re.compile(r"^[A-Za-z0-9*._~-]+$")
_PATH = re.compile(r"^[^\s;{}'\"$#]+$")
_PLACEHOLDER = re.compile(r"\$\{([A-Z_]+)\}")


class ConfigError(ValueError):
    """An option that cannot go into the nginx configuration; the message names it."""


@dataclass(frozen=True)
class ProxyConfig:
    upstreams: tuple[str, ...]
    """``host:port`` of every app instance (a compose service name resolves to all its replicas)."""
    listen: str = "80"
    """Where plain HTTP is served (``port`` or ``address:port``); with TLS it only redirects to HTTPS."""
    tls_listen: str = "443"
    server_name: str = "localhost"
    tls_certificate: str | None = None
    tls_certificate_key: str | None = None

    @property
    def tls(self) -> bool:
        return self.tls_certificate is not None

    def check(self) -> None:
        """Raise ConfigError naming the first bad option."""
        if not self.upstreams:
            raise ConfigError("IODA_PROXY_UPSTREAMS / --upstream: at least one app instance (host:port) is needed")
        for upstream in self.upstreams:
            if not _UPSTREAM.match(upstream) or not 0 < int(upstream.rsplit(":", 1)[1]) < 65536:
                raise ConfigError(f"IODA_PROXY_UPSTREAMS / --upstream: {upstream!r} is not host:port")
        for name, value in (("IODA_PROXY_LISTEN", self.listen), ("IODA_PROXY_TLS_LISTEN", self.tls_listen)):
            if not _LISTEN.match(value) or not 0 < int(value.rsplit(":", 1)[-1]) < 65536:
                raise ConfigError(f"{name}: {value!r} is not a port or address:port")
        names = self.server_name.split()
        if not names or not all(_SERVER_NAME.match(n) for n in names):
            raise ConfigError(f"IODA_SERVER_NAME: {self.server_name!r} is not a host name (e.g. study.example.org)")
        if (self.tls_certificate is None) != (self.tls_certificate_key is None):
            raise ConfigError("IODA_TLS_CERTIFICATE and IODA_TLS_CERTIFICATE_KEY go together: set both or neither")
        paths = (("IODA_TLS_CERTIFICATE", self.tls_certificate), ("IODA_TLS_CERTIFICATE_KEY", self.tls_certificate_key))
        for name, path in paths:
            if path is not None and not _PATH.match(path):
                raise ConfigError(f"{name}: {path!r} is not a usable file path")


def _fill(template: str, values: Mapping[str, str]) -> str:
    def one(match: re.Match[str]) -> str:
        name = match.group(1)
        if name not in values:
            raise KeyError(f"the template uses ${{{name}}}, which the renderer does not know")
        return values[name]

    return _PLACEHOLDER.sub(one, template)


def render_site(config: ProxyConfig, served_from: str | Path) -> str:
    """The http-context configuration; ``served_from`` is where nginx finds ``ioda-paused.html``."""
    config.check()
    if not _PATH.match(str(served_from)):
        raise ConfigError(f"--served-from: {str(served_from)!r} is not a usable directory path")
    # max_fails: a crashed instance is skipped for 10 s instead of costing every participant a failed request.
    servers = "\n".join(f"    server {u} max_fails=2 fail_timeout=10s;" for u in config.upstreams)
    redirect = tls = ""
    listen = f"    listen {config.listen};"
    if config.tls:
        listen = f"    listen {config.tls_listen} ssl;"
        tls = (
            f"    ssl_certificate {config.tls_certificate};\n"
            f"    ssl_certificate_key {config.tls_certificate_key};\n"
            "    ssl_protocols TLSv1.2 TLSv1.3;\n"
            "    ssl_session_cache shared:ioda_tls:10m;\n"
            "    ssl_session_timeout 1d;\n"
        )
        redirect = (
            "\n# Plain HTTP only sends participants on to HTTPS (the cookie is Secure there).\n"
            "server {\n"
            f"    listen {config.listen};\n"
            f"    server_name {config.server_name};\n"
            "    location / {\n"
            "        return 301 https://$host$request_uri;\n"
            "    }\n"
            "}\n"
        )
    values = {
        "UPSTREAM_SERVERS": servers,
        "REDIRECT_SERVER": redirect,
        "LISTEN": listen,
        "SERVER_NAME": config.server_name,
        "TLS": tls,
        "SERVED_FROM": str(served_from),
    }
    return _fill(TEMPLATE.read_text(), values)


def render_main(site: Path, prefix: Path) -> str:
    """A stand-alone nginx.conf that includes ``site``: nginx as a foreground process with every path in ``prefix``.

    nginx's master creates the temp folders and hands them to its worker user, so ``prefix`` only has to be
    readable by that user (root runs workers as ``nobody``).
    """
    return (
        "# Stand-alone nginx for the IODA platform (tests, or a host without a system nginx); rendered by\n"
        "# deploy/nginx/render.py --main. Run: nginx -p PREFIX -c PREFIX/nginx.conf -e stderr\n"
        "daemon off;\n"
        "worker_processes 1;\n"
        "error_log stderr warn;\n"
        f"pid {prefix}/nginx.pid;\n"
        "events {\n    worker_connections 1024;\n}\n"
        "http {\n"
        "    access_log off;\n"
        f"    client_body_temp_path {prefix}/client_body;\n"
        f"    proxy_temp_path {prefix}/proxy;\n"
        f"    fastcgi_temp_path {prefix}/fastcgi;\n"
        f"    uwsgi_temp_path {prefix}/uwsgi;\n"
        f"    scgi_temp_path {prefix}/scgi;\n"
        "    types {\n        text/html html;\n    }\n"
        f"    include {site};\n"
        "}\n"
    )


def write(config: ProxyConfig, out_dir: Path, served_from: str | Path | None = None, *, main: bool = False) -> Path:
    """Write ``ioda.conf`` and the pause page into ``out_dir`` (and ``nginx.conf`` with ``main``); the site's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    site = out_dir / SITE_FILE
    site.write_text(render_site(config, served_from or out_dir))
    shutil.copyfile(PAUSED_PAGE, out_dir / "ioda-paused.html")
    if main:
        (out_dir / "nginx.conf").write_text(render_main(site, out_dir))
    return site


def _relative_to(base: str | None, path: str | None) -> str | None:
    """A relative certificate path is read from ``base`` (compose mounts the host's TLS folder there)."""
    if not path:
        return None
    return str(Path(base) / path) if base and not Path(path).is_absolute() else path


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def main(argv: Sequence[str] | None = None, env: Mapping[str, str] = os.environ) -> int:
    parser = _Parser(prog="render.py", description="Render the nginx configuration of the IODA platform.")
    parser.add_argument("--upstream", action="append", help="an app instance, host:port (repeatable)")
    parser.add_argument("--listen", default=env.get("IODA_PROXY_LISTEN", "80"))
    parser.add_argument("--tls-listen", default=env.get("IODA_PROXY_TLS_LISTEN", "443"))
    parser.add_argument("--server-name", default=env.get("IODA_SERVER_NAME") or "localhost")
    parser.add_argument("--tls-certificate", default=env.get("IODA_TLS_CERTIFICATE") or None)
    parser.add_argument("--tls-certificate-key", default=env.get("IODA_TLS_CERTIFICATE_KEY") or None)
    parser.add_argument("--tls-base", help="folder that relative certificate paths are read from")
    parser.add_argument("--out-dir", required=True, type=Path)
    parser.add_argument("--served-from", help="where nginx sees --out-dir, if elsewhere (another container)")
    parser.add_argument("--main", action="store_true", help="also write a stand-alone nginx.conf")
    args = parser.parse_args(argv)
    upstreams = args.upstream or [u.strip() for u in env.get("IODA_PROXY_UPSTREAMS", "").split(",") if u.strip()]
    config = ProxyConfig(
        upstreams=tuple(upstreams),
        listen=args.listen,
        tls_listen=args.tls_listen,
        server_name=args.server_name,
        tls_certificate=_relative_to(args.tls_base, args.tls_certificate),
        tls_certificate_key=_relative_to(args.tls_base, args.tls_certificate_key),
    )
    try:
        site = write(config, args.out_dir, args.served_from, main=args.main)
    except (ConfigError, OSError) as exc:
        print(f"render.py: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"wrote {site} ({'HTTPS' if config.tls else 'HTTP'}, {len(upstreams)} upstream(s), {config.server_name})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
