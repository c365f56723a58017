"""DDS access control: the SROS2 policy, the generated keystore (certificate chain, S/MIME
signatures, XML documents), and enforcement where a security-enabled DDS is present (skipped with
the reason elsewhere)."""

from __future__ import annotations

import datetime as dt
import glob
import os
import shutil
import stat
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from micro_platform_hw import dds_security as S

ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / 'scripts' / 'dds_enforcement_probe.py'
VOLTAGE = 'rt/platform/fine/voltage_cmd'
COARSE = 'rt/platform/coarse/position_cmd'


@pytest.fixture(scope='module')
def keystore(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('ks') / 'keystore'
    made = S.create_keystore(path)
    assert made == [f'/platform/{n}' for n in S.NODE_ACCESS]
    return path


def _publishers(topic: str, **kw: object) -> set[str]:
    return {n for n in S.NODE_ACCESS if topic in S.dds_topics(n, **kw)[0]}  # type: ignore[arg-type]


def test_only_the_controller_and_the_bridge_loop_command_voltages() -> None:
    """fine/voltage_cmd: fine_controller and hardware_bridge only (experiment with
    allow_identification); coarse/position_cmd: coordinator only."""
    assert _publishers(VOLTAGE) == {'fine_controller', 'hardware_bridge'}
    assert _publishers(VOLTAGE, allow_identification=True) == {
        'fine_controller',
        'hardware_bridge',
        'experiment',
    }
    assert _publishers(COARSE) == {'coordinator'}
    assert 'rt/platform/fine/voltage_cmd' in S.dds_topics('recorder')[1]  # the recorder may listen


def test_policy_xml_structure() -> None:
    """One enclave per node; each profile offers the standard node services; lifecycle nodes their
    five."""
    root = ET.fromstring(S.policy_xml())
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    enclaves = root.findall('./enclaves/enclave')
    assert [e.get('path') for e in enclaves] == [f'/platform/{n}' for n in S.NODE_ACCESS]
    for e in enclaves:
        node = e.get('path').rsplit('/', 1)[1]  # type: ignore[union-attr]
        (profile,) = e.findall('./profiles/profile')
        assert profile.get('ns') == '/platform' and profile.get('node') == node
        served = {s.text for s in profile.findall("./services[@reply='ALLOW']/service")}
        assert set(S.STANDARD_NODE_SERVICES) <= served
        assert (set(S.LIFECYCLE_SERVICES) <= served) == S.NODE_ACCESS[node].lifecycle
        published = {t.text for t in profile.findall("./topics[@publish='ALLOW']/topic")}
        assert ('fine/voltage_cmd' in published) == (
            node in ('fine_controller', 'hardware_bridge')
        )
        assert ('coarse/position_cmd' in published) == (node == 'coordinator')
        assert {'/rosout', '/parameter_events'} <= published


def test_service_and_action_mangling() -> None:
    """Services map to rq/...Request and rr/...Reply, actions to their _action services and
    topics."""
    pub, sub = S.dds_topics('hardware_bridge')
    assert 'rq/platform/hardware_bridge/reset_faultRequest' in sub
    assert 'rr/platform/hardware_bridge/reset_faultReply' in pub
    assert (
        'rr/platform/hardware_bridge/get_stateReply' in pub
        and 'rt/platform/hardware_bridge/transition_event' in pub
    )
    pub, sub = S.dds_topics('coordinator')
    assert (
        'rr/platform/move_to/_action/send_goalReply' in pub
        and 'rt/platform/move_to/_action/feedback' in pub
    )
    pub, sub = S.dds_topics('experiment')
    assert (
        'rq/platform/move_to/_action/send_goalRequest' in pub
        and 'rt/platform/move_to/_action/status' in sub
    )
    pub, sub = S.dds_topics('operator')
    assert 'rq/platform/hardware_bridge/reset_faultRequest' in pub and not any(
        t.startswith('rt/') and 'rosout' not in t and 'parameter_events' not in t for t in pub
    )


def test_keystore_layout_and_modes(keystore: Path) -> None:
    """sros2's layout; private keys readable by the owner only."""
    for rel in (
        'public/ca.cert.pem',
        'public/identity_ca.cert.pem',
        'public/permissions_ca.cert.pem',
        'private/ca.key.pem',
        'enclaves/governance.xml',
        'enclaves/governance.p7s',
    ):
        assert (keystore / rel).is_file(), rel
    for node in S.NODE_ACCESS:
        d = keystore / 'enclaves' / 'platform' / node
        for name in (
            'cert.pem',
            'key.pem',
            'permissions.xml',
            'permissions.p7s',
            'governance.p7s',
            'identity_ca.cert.pem',
            'permissions_ca.cert.pem',
        ):
            assert (d / name).is_file(), (node, name)
        assert stat.S_IMODE((d / 'key.pem').stat().st_mode) == 0o600
    assert stat.S_IMODE((keystore / 'private' / 'ca.key.pem').stat().st_mode) == 0o600
    with pytest.raises(SystemExit, match='not empty'):
        S.create_keystore(keystore)


def test_certificates_chain_to_the_ca(keystore: Path) -> None:
    """Each enclave certificate is issued and signed by the CA, CN = enclave path = the grant's
    subject; ECDSA P-256."""
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    ca = x509.load_pem_x509_certificate((keystore / 'public' / 'ca.cert.pem').read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for node in S.NODE_ACCESS:
        d = keystore / 'enclaves' / 'platform' / node
        cert = x509.load_pem_x509_certificate((d / 'cert.pem').read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if the signature or issuer do not match
        cn = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
        assert cn == f'/platform/{node}'
        assert (
            isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
            and cert.public_key().curve.name == 'secp256r1'
        )
        grant = ET.parse(d / 'permissions.xml').getroot().find('./permissions/grant')
        assert grant is not None and grant.findtext('subject_name') == f'CN={cn}'
        assert grant.findtext('default') == 'DENY'
        not_after = dt.datetime.fromisoformat(grant.findtext('./validity/not_after'))  # type: ignore[arg-type]
        assert not_after.replace(
            tzinfo=dt.timezone.utc
        ) <= cert.not_valid_after_utc + dt.timedelta(seconds=1)


@pytest.mark.skipif(
    shutil.which('openssl') is None, reason='openssl command not found (needed to verify S/MIME)'
)
def test_signatures_verify_with_openssl(keystore: Path, tmp_path: Path) -> None:
    """`openssl smime -verify` accepts every .p7s against the CA and gives back exactly the signed
    XML; a tampered permissions document fails."""
    ca = keystore / 'public' / 'permissions_ca.cert.pem'
    docs = [(keystore / 'enclaves' / 'governance.p7s', keystore / 'enclaves' / 'governance.xml')]
    docs += [
        (
            keystore / 'enclaves' / 'platform' / n / 'permissions.p7s',
            keystore / 'enclaves' / 'platform' / n / 'permissions.xml',
        )
        for n in S.NODE_ACCESS
    ]
    for p7s, xml in docs:
        out = tmp_path / 'out.xml'
        r = subprocess.run(
            [
                'openssl',
                'smime',
                '-verify',
                '-text',
                '-in',
                str(p7s),
                '-CAfile',
                str(ca),
                '-out',
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0 and 'Verification successful' in r.stderr, (p7s, r.stderr)
        assert out.read_bytes().replace(b'\r\n', b'\n') == xml.read_bytes()
    p7s = docs[1][0].read_bytes().replace(b'<default>DENY</default>', b'<default>ALLOW</default>')
    bad = tmp_path / 'bad.p7s'
    bad.write_bytes(p7s)
    r = subprocess.run(
        [
            'openssl',
            'smime',
            '-verify',
            '-text',
            '-in',
            str(bad),
            '-CAfile',
            str(ca),
            '-out',
            os.devnull,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0


def _schema_dir() -> Path | None:
    """sros2's schema folder (policy.xsd, dds/governance.xsd, dds/permissions.xsd) where an install
    has it."""
    candidates = [os.environ.get('SROS2_SCHEMAS_DIR', '')]
    prefixes = [
        p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p
    ]  # a sourced install
    for base in (sys.prefix, '/opt/ros/jazzy', *prefixes):
        candidates += glob.glob(f'{base}/**/sros2/policy/schemas', recursive=True)
    for c in candidates:
        if c and (Path(c) / 'dds' / 'permissions.xsd').is_file():
            return Path(c)
    return None


def test_documents_valid_against_the_dds_security_schemas(keystore: Path, tmp_path: Path) -> None:
    """governance.xml and every permissions.xml against the OMG DDS-Security XSDs, the policy
    against sros2's policy.xsd (its xml:base import resolved by a local stand-in schema)."""
    lxml = pytest.importorskip(
        'lxml.etree', reason='lxml not installed (pip install lxml) to validate XML schemas'
    )
    schemas = _schema_dir()
    if schemas is None:
        pytest.skip(
            'no sros2 schema folder found (set SROS2_SCHEMAS_DIR to .../sros2/policy/schemas)'
        )
    gov = lxml.XMLSchema(lxml.parse(str(schemas / 'dds' / 'governance.xsd')))
    gov.assertValid(lxml.parse(str(keystore / 'enclaves' / 'governance.xml')))
    perm = lxml.XMLSchema(lxml.parse(str(schemas / 'dds' / 'permissions.xsd')))
    for node in S.NODE_ACCESS:
        perm.assertValid(
            lxml.parse(str(keystore / 'enclaves' / 'platform' / node / 'permissions.xml'))
        )
    xml_xsd = tmp_path / 'xml.xsd'
    xml_xsd.write_text(
        '<xs:schema xmlns:xs="http://www.w3.org/2001/XMLSchema" '
        'targetNamespace="http://www.w3.org/XML/1998/namespace">'
        '<xs:attribute name="base" type="xs:anyURI"/></xs:schema>'
    )
    text = (
        (schemas / 'policy.xsd')
        .read_text()
        .replace('http://www.w3.org/2001/03/xml.xsd', xml_xsd.as_uri())
    )
    policy = lxml.XMLSchema(lxml.fromstring(text.encode()))
    policy.assertValid(lxml.fromstring(S.policy_xml().encode()))


def test_cli(tmp_path: Path) -> None:
    """policy prints the XML, env the three variables, create-keystore refuses a bad domain id."""

    def run(*a: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, '-m', 'micro_platform_hw.dds_security', *a],
            capture_output=True,
            text=True,
            timeout=120,
        )

    r = run('policy')
    assert r.returncode == 0 and ET.fromstring(r.stdout).tag == 'policy'
    r = run('env', str(tmp_path))
    assert (
        r.returncode == 0
        and 'export ROS_SECURITY_ENABLE=true' in r.stdout
        and 'ROS_SECURITY_STRATEGY=Enforce' in r.stdout
    )
    r = run('create-keystore', str(tmp_path / 'k'), '--domain-id', '300')
    assert r.returncode == 2 and '--domain-id must be in 0..230' in r.stderr


#: A ROS 2 install with a security-enabled DDS to run the probes in: the path of its environment
#: script (e.g. the env.sh of a source-built Jazzy with Cyclone DDS security); empty: this venv.
SECURE_ROS_SETUP = os.environ.get('MICRO_PLATFORM_SECURE_ROS_SETUP', '')


def _probe(keystore: Path, domain: int, *args: str, secure: bool = True) -> subprocess.Popen:
    env = {
        **os.environ,
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    }
    if secure:
        env.update(S.security_env(keystore))
    else:
        for k in S.security_env(keystore):
            env.pop(k, None)
    if SECURE_ROS_SETUP:
        cmd = [
            'bash',
            '-c',
            f'source {SECURE_ROS_SETUP} && export ROS_DOMAIN_ID={domain} && exec python3 "$@"',
            'probe',
            str(PROBE),
            *args,
        ]
    else:
        cmd = [sys.executable, str(PROBE), *args]
    return subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _await_line(proc: subprocess.Popen, word: str, *, max_lines: int = 50) -> bool:
    """Read the process's output until a line holds ``word`` (True) or it ends (False)."""
    assert proc.stdout is not None
    for _ in range(max_lines):
        line = proc.stdout.readline()
        if not line:
            return False
        if word in line:
            return True
    return False


def test_enforcement_rogue_enclave_cannot_command_voltages(keystore: Path, tmp_path: Path) -> None:
    """With DDS security on, real processes: fine_controller's enclave reaches a
    hardware_bridge-enclave listener; the recorder's enclave is refused a fine/voltage_cmd writer;
    a participant without security and one whose fine_controller enclave comes from another CA
    reach nothing. Skipped where the DDS has no security plugins (the pip Fast DDS), with the rmw's
    own words; MICRO_PLATFORM_SECURE_ROS_SETUP names a ROS 2 install that has them."""
    from graph_helpers import test_domain_id

    domain, lock = test_domain_id(range(200, 231) if SECURE_ROS_SETUP else range(100, 200))
    try:
        out = _probe(
            keystore, domain, '--role', 'probe', '--enclave', '/platform/fine_controller'
        ).communicate(timeout=120)[0]
        if 'NODE_OK' not in out:
            pytest.skip(
                'no security-enabled DDS here: '
                + next((ln for ln in out.splitlines() if 'NODE_REFUSED' in ln), out[-200:])
            )
        rogue = tmp_path / 'rogue_keystore'
        S.create_keystore(rogue, nodes=('fine_controller',))  # right enclave name, wrong CA
        results = {}
        for label, ks, enclave, secure in [
            ('controller', keystore, '/platform/fine_controller', True),
            ('recorder', keystore, '/platform/recorder', True),
            ('unsecured', keystore, '/platform/fine_controller', False),
            ('other CA', rogue, '/platform/fine_controller', True),
        ]:
            listener = _probe(
                keystore,
                domain,
                '--role',
                'listener',
                '--enclave',
                '/platform/hardware_bridge',
                '--seconds',
                '12',
            )
            assert _await_line(listener, 'LISTENING'), 'listener did not start'
            talk = _probe(
                ks,
                domain,
                '--role',
                'talker',
                '--enclave',
                enclave,
                '--seconds',
                '8',
                secure=secure,
            )
            said = talk.communicate(timeout=90)[0]
            heard = listener.communicate(timeout=90)[0]
            results[label] = (said[-300:], heard[-100:])
        assert (
            'PUBLISHER_CREATED' in results['controller'][0]
            and 'RECEIVED 3' in results['controller'][1]
        ), results
        assert (
            'PUBLISHER_REFUSED' in results['recorder'][0]
            and 'RECEIVED 0' in results['recorder'][1]
        ), results
        assert 'RECEIVED 0' in results['unsecured'][1], results
        assert 'RECEIVED 0' in results['other CA'][1], results
    finally:
        lock.close()
