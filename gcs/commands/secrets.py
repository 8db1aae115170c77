"""`gcs secrets init DIR`: the CA, per-role certificates and passwords, the router's config
with its access control, and the fleet's MAVLink signing key (gcs.io.secrets)."""

from __future__ import annotations

from pathlib import Path


def register(sub):
    p = sub.add_parser("secrets", help="create the credentials of a secured deployment (TLS, auth, ACL, signing key)")
    s2 = p.add_subparsers(dest="secrets_command", required=True)
    i = s2.add_parser("init", help="create DIR with a CA, per-role certificates, router config + ACL, signing key",
                      description="Creates DIR (mode 0700, every file 0600): ca.crt/ca.key, ROLE.crt/.key/.password "
                      "for router, gcs, operator, watcher and each rover host, router-users.txt, router.json5 "
                      "(TLS + mTLS + user/password + access control), roles.json, mavlink-signing.key. "
                      "Refuses to overwrite a non-empty DIR without --force.")
    i.add_argument("dir", type=Path, metavar="DIR")
    i.add_argument("--fleet", default="sim", help="fleet name the ACL is written for (default sim)")
    i.add_argument("--rovers", metavar="SYSIDS", help="one rover host credential per sysid: rover-N (e.g. 1-3)")
    i.add_argument("--rover-hosts", action="append", default=[], metavar="NAME=SYSIDS",
                   help="one credential for a process hosting several rovers, e.g. sim=1-3 (repeat)")
    i.add_argument("--router-address", action="append", default=[], metavar="HOST",
                   help="another address the router's certificate is valid for (besides 127.0.0.1, localhost)")
    i.add_argument("--force", action="store_true", help="overwrite an existing secrets directory")
    i.set_defaults(func=run_command)


def run_command(args) -> int:
    from gcs.io.secrets import init_secrets, rover_hosts

    hosts = rover_hosts(args.rovers, args.rover_hosts)
    roles = init_secrets(args.dir, args.fleet, hosts, force=args.force, router_addresses=tuple(args.router_address))
    print(f"secrets for fleet {args.fleet!r} in {args.dir} (0700; files 0600): roles {', '.join(roles)}; "
          + "; ".join(f"{h} serves sysids {','.join(map(str, s))}" for h, s in hosts.items()))
    print(f"  router: gcs router --secrets {args.dir} --listen tls/127.0.0.1:7447")
    print(f"  rovers: python -m sim.rover --secrets {args.dir} --role {next(iter(hosts))} ...")
    print(f"  gcs run: [security] secrets_dir = \"{args.dir}\" (role gcs) in the fleet config")
    print("  keep ca.key offline once every certificate is issued")
    return 0
