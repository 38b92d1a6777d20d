"""Units of the secured link (issue 13): the ACL generated from the vehicle list, the credentials and
password files, the SITL config keys; and that zenoh 1.10 accepts what we generate."""

from __future__ import annotations

import json
import stat

import pytest
import zenoh
from _proc_helpers import loopback_config
from hypothesis import given, settings
from hypothesis import strategies as st

from qdelay_sitl.console.settings import check_no_conflict, load_sitl_config
from qdelay_sitl.strict import ConfigError
from qdelay_sitl.wire import keys
from qdelay_sitl.zenoh_security import (
    acl,
    generate_credentials,
    parse_username,
    read_credentials,
    read_password_file,
    secure_router,
    write_secret,
)

vehicle_ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=12)


def _rights(block: dict, user: str, message: str, flow: str) -> set[str]:
    """Key expressions ``user`` may ``message`` on ``flow`` under ``block``."""
    rules = {r["id"]: r for r in block["rules"]}
    subj = {s["id"] for s in block["subjects"] if user in s.get("usernames", [])}
    out: set[str] = set()
    for pol in block["policies"]:
        if subj & set(pol["subjects"]):
            for rid in pol["rules"]:
                r = rules[rid]
                if message in r["messages"] and flow in r["flows"] and r["permission"] == "allow":
                    out |= set(r["key_exprs"])
    return out


@settings(max_examples=50, deadline=None)
@given(st.lists(vehicle_ids, min_size=1, max_size=4, unique=True))
def test_acl_gives_each_role_put_rights_on_its_own_vehicle_keys_only(fleet):
    users = [f"{v}.{r}" for v in fleet for r in ("plant", "gateway")] + ["kit.observer"]
    block = acl(users)
    assert block["default_permission"] == "deny" and block["enabled"] is True
    for v in fleet:
        assert _rights(block, f"{v}.gateway", "put", "ingress") == {keys.motors(v), keys.outer(v),
                                                                    keys.onboard_config(v)}
        assert _rights(block, f"{v}.plant", "put", "ingress") == {keys.state(v), keys.link(v),
                                                                  keys.onboard_status(v)}
        assert _rights(block, f"{v}.gateway", "liveliness_token", "ingress") == {keys.alive(v, "gateway")}
        assert _rights(block, f"{v}.plant", "liveliness_token", "ingress") == {keys.alive(v, "plant")}
        for role in ("plant", "gateway"):  # sees its own vehicle only
            assert _rights(block, f"{v}.{role}", "put", "egress") == {f"qdelay/{v}/**"}
    for message in ("put", "delete", "liveliness_token", "declare_queryable", "query", "reply"):
        assert _rights(block, "kit.observer", message, "ingress") == set(), message
    assert _rights(block, "kit.observer", "declare_subscriber", "ingress") == {"qdelay/**"}
    assert not any(keys.delay_set(v) in _rights(block, u, "put", "ingress") for v in fleet for u in users)


def test_acl_gives_no_rights_to_users_of_vehicles_outside_the_fleet():
    block = acl(["uav1.gateway", "uav2.gateway"], vehicles=["uav1"])
    assert _rights(block, "uav2.gateway", "put", "ingress") == set()
    assert _rights(block, "uav1.gateway", "put", "ingress")


@settings(max_examples=30, deadline=None)
@given(st.lists(vehicle_ids.filter(lambda v: v != "fleet"), min_size=1, max_size=4, unique=True))
def test_acl_gives_a_fleet_process_each_roles_rights_on_every_fleet_vehicle_and_nothing_more(fleet):
    # issue 10: fleet.plant / fleet.gateway are the one plant / gateway process serving the whole fleet
    block = acl(["fleet.plant", "fleet.gateway", "uavX.gateway", "kit.observer"], vehicles=fleet)
    assert _rights(block, "fleet.plant", "put", "ingress") == {
        k for v in fleet for k in (keys.state(v), keys.link(v), keys.onboard_status(v))}
    assert _rights(block, "fleet.gateway", "put", "ingress") == {
        k for v in fleet for k in (keys.motors(v), keys.outer(v), keys.onboard_config(v))}
    assert _rights(block, "fleet.gateway", "liveliness_token", "ingress") == {keys.alive(v, "gateway") for v in fleet}
    assert _rights(block, "fleet.plant", "put", "egress") == {f"qdelay/{v}/**" for v in fleet}
    assert _rights(block, "uavX.gateway", "put", "ingress") == set()  # not in the fleet


def test_acl_refuses_the_fleet_prefix_as_a_vehicle_id_and_gives_fleet_users_nothing_without_a_fleet():
    with pytest.raises(ValueError, match="reserved"):
        acl(["fleet.plant"], vehicles=["fleet"])
    block = acl(["fleet.plant", "kit.observer"])  # no vehicle user and no --vehicle list: an empty fleet
    assert _rights(block, "fleet.plant", "put", "ingress") == set()


def test_acl_with_mutual_tls_requires_the_certificate_name_and_the_user_in_one_subject():
    block = acl(["uav1.plant"], by_cert=True)
    assert block["subjects"] == [{"id": "uav1.plant", "usernames": ["uav1.plant"],
                                  "cert_common_names": ["uav1.plant"]}]


def test_zenoh_accepts_the_generated_router_config(tmp_path):
    creds = generate_credentials(tmp_path, ["uav1", "uav2"], ["kit", "relay"])
    cfg = zenoh.Config()
    summary = secure_router(cfg, creds.dictionary)
    assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"
    assert json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")) == str(creds.dictionary.resolve())
    assert "6 users" in summary and "uav1" in summary
    assert not any(p.read_text().strip() in summary for p in creds.password_files.values())


def test_generated_credentials_are_0600_random_and_match_the_dictionary(tmp_path):
    a = generate_credentials(tmp_path / "a", ["uav1"])
    b = generate_credentials(tmp_path / "b", ["uav1"])
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o700
    users = read_credentials(a.dictionary)
    assert sorted(users) == ["kit.observer", "uav1.gateway", "uav1.plant"]
    for user, path in a.password_files.items():
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert read_password_file(path) == users[user]
        assert len(users[user]) >= 24
    assert read_credentials(b.dictionary) != users


@pytest.mark.parametrize("text, where", [
    ("uav1.plant\n", "line 1: expected user:password"),
    ("uav1.plant:pw\nuav1.gateway:\n", "line 2: empty user or password"),
    ("uav1.plant:pw\nuav1.plant:other\n", "line 2: user 'uav1.plant' listed twice"),
    ("admin:secret1\n", "line 1: user name 'admin' must be"),
    ("\n\n", "no user:password line"),
])
def test_bad_credentials_file_is_refused_naming_the_line_never_the_password(tmp_path, text, where):
    f = write_secret(tmp_path / "credentials", text)
    with pytest.raises(ConfigError) as e:
        read_credentials(f)
    assert where in str(e.value)
    assert "secret1" not in str(e.value) and "other" not in str(e.value)


def test_shared_password_file_is_used_but_warned_about(tmp_path, caplog):
    f = tmp_path / "p"
    f.write_text("pw\n")
    f.chmod(0o644)
    assert read_password_file(f) == "pw"
    assert "readable by group or others" in caplog.text


def test_username_convention():
    assert parse_username("uav-1.gateway") == ("uav-1", "gateway")
    for bad in ("uav1", "uav1.pilot", ".plant", "a b.plant", "uav1.plant.x"):
        with pytest.raises(ValueError):
            parse_username(bad)


def test_sitl_config_login_keys_load_and_a_password_in_the_config_is_refused(tmp_path):
    pw = write_secret(tmp_path / "uav1.plant.password", "pw\n")
    cfg = loopback_config(tmp_path, "uav1", {"duration_s": 1.0},
                          plant={"username": "uav1.plant", "password_file": "uav1.plant.password"})
    c, _ = load_sitl_config(cfg)
    check_no_conflict(c)
    assert c.plant.auth.username == "uav1.plant" and c.plant.auth.password_file == pw
    assert c.gateway.auth is None
    for plant, key in [({"username": "uav1.plant"}, "plant.password_file"),
                       ({"password_file": "x"}, "plant.username"),
                       ({"username": "uav1.plant", "password_file": "x", "password": "pw"}, "plant.password"),
                       ({"username": "root", "password_file": "uav1.plant.password"}, "plant.username"),
                       ({"tls_certificate": "c.pem"}, "plant.tls_certificate")]:
        bad = loopback_config(tmp_path, "uav1", {"duration_s": 1.0}, plant=plant)
        with pytest.raises(ConfigError) as e:
            load_sitl_config(bad)
        assert key in str(e.value), (plant, str(e.value))
    missing = loopback_config(tmp_path, "uav1", {"duration_s": 1.0},
                              plant={"username": "uav1.plant", "password_file": "nope.password"})
    with pytest.raises(ConfigError, match="plant.password_file: file not found"):
        check_no_conflict(load_sitl_config(missing)[0])
