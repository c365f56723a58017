"""DDS access control for the node graph: the SROS2 policy, and a keystore made without the
``sros2`` CLI.

Who may do what is one table, :data:`NODE_ACCESS` (one enclave per node, ``/platform/<node>``).
From it:

- :func:`policy_xml`: the policy in the SROS2 policy format (``<policy
  version="0.2.0"><enclaves>...``), the file ``ros2 security create_permission`` /
  ``generate_artifacts -p`` take where the CLI exists;
- :func:`permissions_xml`: the DDS-Security permissions document of one enclave (topics mangled the
  way ROS 2 maps them onto DDS: ``rt/`` topics, ``rq/...Request`` and ``rr/...Reply`` for services,
  actions as their three services and two topics), default DENY;
- :func:`governance_xml`: the domain rules (no unauthenticated participants, join access control,
  encrypted discovery and liveliness, signed RTPS, read and write access control on every topic);
  the DDS documents carry no XML declaration (Cyclone DDS's security parser rejects one);
- :func:`create_keystore`: a keystore laid out as ``sros2`` lays it out (``public/``, ``private/``,
  ``enclaves/governance.p7s``, ``enclaves/<enclave>/{cert,key}.pem, permissions.{xml,p7s}``), with
  an ECDSA P-256 CA (DDS-Security 9.3.1) and S/MIME signatures made with the ``cryptography``
  package.

Only ``fine_controller`` and ``hardware_bridge`` (whose inner loop runs the law beside the I/O) may
publish ``fine/voltage_cmd``; only ``coordinator`` may publish ``coarse/position_cmd``.
``experiment`` gets the voltage topic only with ``allow_identification`` (its sine-dwell
identification drives the plant itself).

Command line: ``python -m micro_platform_hw.dds_security create-keystore DIR``, ``policy``, ``env
DIR`` (run ``--help``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

__all__ = [
    'NodeAccess',
    'NODE_ACCESS',
    'STANDARD_NODE_SERVICES',
    'LIFECYCLE_SERVICES',
    'enclave_of',
    'policy_xml',
    'permissions_xml',
    'governance_xml',
    'dds_topics',
    'create_keystore',
    'security_env',
    'enclave_args',
    'main',
]

#: Largest domain id in the documents: Cyclone DDS's security parser refuses ids above 230.
MAX_DOMAIN_ID = 230
#: Services every rclpy node of Jazzy offers (parameters, type descriptions), relative to the node
#: (``~/``).
STANDARD_NODE_SERVICES = (
    '~/describe_parameters',
    '~/get_parameter_types',
    '~/get_parameters',
    '~/list_parameters',
    '~/set_parameters',
    '~/set_parameters_atomically',
    '~/get_type_description',
)
#: Services of a lifecycle node (``ros2 lifecycle ...``).
LIFECYCLE_SERVICES = (
    '~/change_state',
    '~/get_state',
    '~/get_available_states',
    '~/get_available_transitions',
    '~/get_transition_graph',
)
#: Topics every node publishes.
STANDARD_PUBLISH = ('/rosout', '/parameter_events')
#: Topics every node may subscribe to (sim time, parameter events).
STANDARD_SUBSCRIBE = ('/clock', '/parameter_events')


@dataclass(frozen=True)
class NodeAccess:
    """What one node may do (names relative to the namespace, ``~/`` to the node, or absolute)."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    services: tuple[str, ...] = ()  # served (reply)
    clients: tuple[str, ...] = ()  # called (request)
    action_servers: tuple[str, ...] = ()
    action_clients: tuple[str, ...] = ()
    lifecycle: bool = False


#: The graph's access table (SPEC section 3 topics; docs/security.md explains each grant).
NODE_ACCESS: dict[str, NodeAccess] = {
    'fine_controller': NodeAccess(
        publish=('fine/voltage_cmd', '/diagnostics'),
        subscribe=('pose_cmd', 'pose', 'move/reference', 'coarse/state'),
        lifecycle=True,
    ),
    'hardware_bridge': NodeAccess(
        publish=('scales', '/diagnostics', '/clock', 'fine/voltage_cmd'),
        subscribe=('fine/voltage_cmd', 'coarse/position_cmd', 'pose_cmd'),
        services=('~/reset_fault',),
        lifecycle=True,
    ),
    'plant_simulator': NodeAccess(
        publish=('scales', '/diagnostics', '/clock', 'coarse/state'),
        subscribe=('fine/voltage_cmd', 'coarse/position_cmd', '/diagnostics'),
        lifecycle=True,
    ),
    'kinematics': NodeAccess(
        publish=('pose', '/diagnostics'),
        subscribe=('scales', 'coarse/state'),
        services=('forward_kinematics', 'inverse_kinematics', 'jacobian'),
    ),
    'coordinator': NodeAccess(
        publish=('coarse/position_cmd', 'move/reference', 'move_cmd', 'pose_cmd', '/diagnostics'),
        subscribe=('pose', 'coarse/state', 'fine/voltage_cmd'),
        action_servers=('move_to',),
        clients=('inverse_kinematics', 'forward_kinematics', 'jacobian'),
    ),
    'experiment': NodeAccess(
        publish=('pose_cmd', '/diagnostics'),
        subscribe=('pose', '/diagnostics'),
        action_clients=('move_to',),
    ),
    'recorder': NodeAccess(
        subscribe=(
            'pose_cmd',
            'pose',
            'scales',
            'fine/voltage_cmd',
            'coarse/position_cmd',
            'coarse/state',
            'move/reference',
            'move_cmd',
            '/diagnostics',
        )
    ),
    # people and tools (ros2 topic echo, ros2 lifecycle set, reset_fault): read everything, command
    # nothing
    'operator': NodeAccess(
        subscribe=(
            'pose_cmd',
            'pose',
            'scales',
            'fine/voltage_cmd',
            'coarse/position_cmd',
            'coarse/state',
            '/diagnostics',
        ),
        clients=(
            'hardware_bridge/reset_fault',
            'forward_kinematics',
            'inverse_kinematics',
            'jacobian',
            *(
                f'{n}/{s[2:]}'
                for n in ('hardware_bridge', 'fine_controller', 'plant_simulator')
                for s in LIFECYCLE_SERVICES + STANDARD_NODE_SERVICES
            ),
        ),
    ),
}


def enclave_of(node: str, *, namespace: str = '/platform') -> str:
    """The enclave path of ``node``: ``<namespace>/<node>``."""
    return f'{namespace.rstrip("/")}/{node}'


def _access(node: str, *, allow_identification: bool) -> NodeAccess:
    acc = NODE_ACCESS[node]
    if node == 'experiment' and allow_identification:
        acc = NodeAccess(**{**acc.__dict__, 'publish': acc.publish + ('fine/voltage_cmd',)})
    return acc


def _fqn(name: str, *, namespace: str, node: str) -> str:
    """Fully qualified ROS name: absolute kept, ``~/x`` -> ``/ns/node/x``, relative ->
    ``/ns/x``."""
    if name.startswith('/'):
        return name
    ns = namespace.rstrip('/')
    if name.startswith('~/'):
        return f'{ns}/{node}/{name[2:]}'
    return f'{ns}/{name}'


# ------------------------------------------------------------------------------------------- polic
def _policy_block(
    tag: str, item: str, names: tuple[str, ...], attr: str, indent: str
) -> list[str]:
    if not names:
        return []
    lines = [f'{indent}<{tag} {attr}="ALLOW">']
    lines += [f'{indent}  <{item}>{escape(n)}</{item}>' for n in names]
    lines.append(f'{indent}</{tag}>')
    return lines


def policy_xml(*, namespace: str = '/platform', allow_identification: bool = False) -> str:
    """The SROS2 policy (format 0.2.0): one enclave per node with one profile."""
    out = ['<?xml version="1.0" encoding="UTF-8"?>', '<policy version="0.2.0">', '  <enclaves>']
    for node in NODE_ACCESS:
        acc = _access(node, allow_identification=allow_identification)
        services = (
            STANDARD_NODE_SERVICES + (LIFECYCLE_SERVICES if acc.lifecycle else ()) + acc.services
        )
        publish = (
            acc.publish + STANDARD_PUBLISH + (('~/transition_event',) if acc.lifecycle else ())
        )
        ind = '          '
        body = (
            _policy_block('topics', 'topic', publish, 'publish', ind)
            + _policy_block(
                'topics', 'topic', acc.subscribe + STANDARD_SUBSCRIBE, 'subscribe', ind
            )
            + _policy_block('services', 'service', services, 'reply', ind)
            + _policy_block('services', 'service', acc.clients, 'request', ind)
            + _policy_block('actions', 'action', acc.action_servers, 'execute', ind)
            + _policy_block('actions', 'action', acc.action_clients, 'call', ind)
        )
        out += [
            f'    <enclave path="{enclave_of(node, namespace=namespace)}">',
            '      <profiles>',
            f'        <profile ns="{namespace}" node="{node}">',
            *body,
            '        </profile>',
            '      </profiles>',
            '    </enclave>',
        ]
    out += ['  </enclaves>', '</policy>', '']
    return '\n'.join(out)


# ------------------------------------------------------------------------------------------- DDS d
def dds_topics(
    node: str, *, namespace: str = '/platform', allow_identification: bool = False
) -> tuple[list[str], list[str]]:
    """(publish, subscribe) DDS topic names of ``node``, as ROS 2 maps its names onto DDS."""
    acc = _access(node, allow_identification=allow_identification)
    q = lambda n: _fqn(n, namespace=namespace, node=node)  # noqa: E731
    pub = [
        f'rt{q(t)}'
        for t in acc.publish
        + STANDARD_PUBLISH
        + (('~/transition_event',) if acc.lifecycle else ())
    ]
    sub = [f'rt{q(t)}' for t in acc.subscribe + STANDARD_SUBSCRIBE]
    for s in STANDARD_NODE_SERVICES + (LIFECYCLE_SERVICES if acc.lifecycle else ()) + acc.services:
        sub.append(f'rq{q(s)}Request')
        pub.append(f'rr{q(s)}Reply')
    for s in acc.clients:
        pub.append(f'rq{q(s)}Request')
        sub.append(f'rr{q(s)}Reply')
    for a in acc.action_servers + acc.action_clients:
        base = q(a)
        calls = [
            f'{base}/_action/send_goal',
            f'{base}/_action/cancel_goal',
            f'{base}/_action/get_result',
        ]
        server = a in acc.action_servers
        for s in calls:
            (sub if server else pub).append(f'rq{s}Request')
            (pub if server else sub).append(f'rr{s}Reply')
        for t in (f'{base}/_action/feedback', f'{base}/_action/status'):
            (pub if server else sub).append(f'rt{t}')
    pub.append('ros_discovery_info')  # rmw graph cache (Jazzy)
    sub.append('ros_discovery_info')
    return sorted(set(pub)), sorted(set(sub))


def _domains_xml(domain_id: int | None, indent: str) -> str:
    if domain_id is None:
        id_range = f'<id_range><min>0</min><max>{MAX_DOMAIN_ID}</max></id_range>'
        return f'{indent}<domains>{id_range}</domains>'
    return f'{indent}<domains><id>{int(domain_id)}</id></domains>'


def governance_xml(*, domain_id: int | None = None) -> str:
    """Domain governance: authenticated participants only, encrypted discovery, access control on
    every topic."""
    return f'''<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
{_domains_xml(domain_id, '      ')}
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
'''  # noqa: E501


def permissions_xml(
    node: str,
    *,
    not_before: _dt.datetime,
    not_after: _dt.datetime,
    namespace: str = '/platform',
    domain_id: int | None = None,
    allow_identification: bool = False,
) -> str:
    """DDS-Security permissions of ``node``'s enclave: one allow rule, default DENY."""
    enclave = enclave_of(node, namespace=namespace)
    pub, sub = dds_topics(node, namespace=namespace, allow_identification=allow_identification)
    fmt = '%Y-%m-%dT%H:%M:%S'
    topics = lambda names: '\n'.join(f'              <topic>{escape(t)}</topic>' for t in names)  # noqa: E731
    return f'''<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="{escape(enclave)}">
      <subject_name>CN={escape(enclave)}</subject_name>
      <validity>
        <not_before>{not_before.strftime(fmt)}</not_before>
        <not_after>{not_after.strftime(fmt)}</not_after>
      </validity>
      <allow_rule>
{_domains_xml(domain_id, '        ')}
        <publish>
          <topics>
{topics(pub)}
          </topics>
        </publish>
        <subscribe>
          <topics>
{topics(sub)}
          </topics>
        </subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
'''  # noqa: E501


# ------------------------------------------------------------------------------------------- keyst
def _crypto():  # noqa: ANN202
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.hazmat.primitives.serialization import pkcs7
    except ImportError:
        raise SystemExit(
            'dds_security: needs the cryptography package (pip install cryptography==46.0.3)'
        ) from None
    return x509, hashes, serialization, ec, pkcs7


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, 'wb') as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def _key_and_cert(
    common_name: str,
    *,
    issuer_key=None,
    issuer_name=None,
    ca: bool,  # noqa: ANN001
    not_before: _dt.datetime,
    not_after: _dt.datetime,
):  # noqa: ANN202
    x509, hashes, _, ec, _ = _crypto()
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(x509.oid.NameOID.COMMON_NAME, common_name)])
    builder = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(issuer_name or name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=ca, path_length=1 if ca else None), critical=True)
    )
    cert = builder.sign(issuer_key or key, hashes.SHA256())
    return key, cert


def _smime_sign(data: bytes, cert, key) -> bytes:  # noqa: ANN001
    """Detached S/MIME signature in text mode, what DDS-Security plugins and ``openssl smime
    -verify`` read."""
    _, hashes, serialization, _, pkcs7 = _crypto()
    return (
        pkcs7.PKCS7SignatureBuilder()
        .set_data(data)
        .add_signer(cert, key, hashes.SHA256())
        .sign(
            serialization.Encoding.SMIME,
            [pkcs7.PKCS7Options.Text, pkcs7.PKCS7Options.DetachedSignature],
        )
    )


def create_keystore(
    path: str | os.PathLike[str],
    *,
    namespace: str = '/platform',
    domain_id: int | None = None,
    validity_days: int = 3650,
    allow_identification: bool = False,
    nodes: tuple[str, ...] | None = None,
) -> list[str]:
    """Create a keystore at ``path`` (must not exist or be empty): CA, governance, one enclave per
    node.

    Returns the enclave paths made. Private keys are written mode 0600.
    """
    _, _, serialization, _, _ = _crypto()
    root = Path(path)
    if root.exists() and any(root.iterdir()):
        raise SystemExit(f'dds_security: {root} exists and is not empty; choose a new directory')
    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)
    nb, na = now - _dt.timedelta(days=1), now + _dt.timedelta(days=validity_days)
    pub, priv, encl = root / 'public', root / 'private', root / 'enclaves'
    for d in (pub, priv, encl):
        d.mkdir(parents=True, exist_ok=True)
    os.chmod(priv, 0o700)
    ca_key, ca_cert = _key_and_cert('micro_platform_ca', ca=True, not_before=nb, not_after=na)
    pem = serialization.Encoding.PEM
    (pub / 'ca.cert.pem').write_bytes(ca_cert.public_bytes(pem))
    _write_private(
        priv / 'ca.key.pem',
        ca_key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
    )
    for role in ('identity_ca', 'permissions_ca'):  # one CA in both roles, as sros2 does
        (pub / f'{role}.cert.pem').symlink_to('ca.cert.pem')
        (priv / f'{role}.key.pem').symlink_to('ca.key.pem')
    gov = governance_xml(domain_id=domain_id).encode()
    (encl / 'governance.xml').write_bytes(gov)
    (encl / 'governance.p7s').write_bytes(_smime_sign(gov, ca_cert, ca_key))
    made = []
    for node in nodes or tuple(NODE_ACCESS):
        enclave = enclave_of(node, namespace=namespace)
        d = encl / enclave.lstrip('/')
        d.mkdir(parents=True, exist_ok=True)
        key, cert = _key_and_cert(
            enclave,
            issuer_key=ca_key,
            issuer_name=ca_cert.subject,
            ca=False,
            not_before=nb,
            not_after=na,
        )
        (d / 'cert.pem').write_bytes(cert.public_bytes(pem))
        _write_private(
            d / 'key.pem',
            key.private_bytes(
                pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            ),
        )
        for name in ('identity_ca.cert.pem', 'permissions_ca.cert.pem'):
            (d / name).symlink_to(os.path.relpath(pub / name, d))
        (d / 'governance.p7s').symlink_to(os.path.relpath(encl / 'governance.p7s', d))
        perm = permissions_xml(
            node,
            not_before=nb,
            not_after=na,
            namespace=namespace,
            domain_id=domain_id,
            allow_identification=allow_identification,
        ).encode()
        (d / 'permissions.xml').write_bytes(perm)
        (d / 'permissions.p7s').write_bytes(_smime_sign(perm, ca_cert, ca_key))
        made.append(enclave)
    return made


def security_env(keystore: str | os.PathLike[str], *, strategy: str = 'Enforce') -> dict[str, str]:
    """The ``ROS_SECURITY_*`` variables that turn security on for processes started with them."""
    return {
        'ROS_SECURITY_KEYSTORE': str(Path(keystore).resolve()),
        'ROS_SECURITY_ENABLE': 'true',
        'ROS_SECURITY_STRATEGY': strategy,
    }


def enclave_args(node: str, *, namespace: str = '/platform') -> list[str]:
    """``--ros-args`` arguments that give ``node`` its enclave."""
    return ['--enclave', enclave_of(node, namespace=namespace)]


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    p = argparse.ArgumentParser(
        prog='dds_security',
        description='DDS security for the micro platform graph: '
        'the SROS2 policy and a keystore (CA, enclaves, signed permissions).',
    )
    sub = p.add_subparsers(dest='cmd', required=True)
    ks = sub.add_parser(
        'create-keystore', help='CA, governance, one enclave per node, signed permissions'
    )
    ks.add_argument('path')
    ks.add_argument('--namespace', default='/platform')
    ks.add_argument(
        '--domain-id',
        type=int,
        default=None,
        help=f'restrict to one ROS_DOMAIN_ID (default: all of 0..{MAX_DOMAIN_ID})',
    )
    ks.add_argument('--validity-days', type=int, default=3650)
    ks.add_argument(
        '--allow-identification',
        action='store_true',
        help='let experiment publish fine/voltage_cmd (sine-dwell identification runs)',
    )
    pol = sub.add_parser('policy', help='print the SROS2 policy XML')
    pol.add_argument('--namespace', default='/platform')
    pol.add_argument('--allow-identification', action='store_true')
    env = sub.add_parser('env', help='print the ROS_SECURITY_* lines to export')
    env.add_argument('path')
    args = p.parse_args(argv)
    if args.cmd == 'policy':
        sys.stdout.write(
            policy_xml(namespace=args.namespace, allow_identification=args.allow_identification)
        )
        return 0
    if args.cmd == 'env':
        for k, v in security_env(args.path).items():
            print(f'export {k}={v}')
        return 0
    if args.domain_id is not None and not 0 <= args.domain_id <= MAX_DOMAIN_ID:
        print(
            f'dds_security: --domain-id must be in 0..{MAX_DOMAIN_ID}, got {args.domain_id}',
            file=sys.stderr,
        )
        return 2
    if not 1 <= args.validity_days <= 36500:
        print(
            f'dds_security: --validity-days must be in 1..36500, got {args.validity_days}',
            file=sys.stderr,
        )
        return 2
    made = create_keystore(
        args.path,
        namespace=args.namespace,
        domain_id=args.domain_id,
        validity_days=args.validity_days,
        allow_identification=args.allow_identification,
    )
    print(f'keystore {args.path}: {len(made)} enclaves ({", ".join(made)})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
