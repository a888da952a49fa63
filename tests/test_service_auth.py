"""Tokens file: digests only, roles, errors that name the file and the entry."""

from __future__ import annotations

import pytest

from fieldrig.service.auth import Principal, TokensError, TokenStore, hash_token


def test_identifies_by_digest_and_grants_viewer_to_operators(tmp_path):
    path = tmp_path / "tokens.toml"
    path.write_text(f'[[token]]\nname = "a"\nrole = "operator"\nsha256 = "{hash_token("s1")}"\n'
                    f'[[token]]\nname = "b"\nrole = "viewer"\nsha256 = "{hash_token("s2")}"\n')
    store = TokenStore.load(path)
    assert store.identify("s1") == Principal("a", "operator")
    assert store.identify("s2") == Principal("b", "viewer")
    assert store.identify("s3") is None
    assert Principal("a", "operator").has("viewer") and not Principal("b", "viewer").has("operator")
    assert "s1" not in path.read_text()


@pytest.mark.parametrize("text,message", [
    ('[[token]]\nname = "x"\nrole = "admin"\nsha256 = "' + "0" * 64 + '"\n', r"token\[0\] \('x'\): role"),
    ('[[token]]\nname = "y"\nrole = "viewer"\nsha256 = "abc"\n', r"token\[0\] \('y'\): sha256"),
    ("[[token]\n", "not valid TOML"),
])
def test_bad_entries_name_the_file_and_entry(tmp_path, text, message):
    path = tmp_path / "tokens.toml"
    path.write_text(text)
    with pytest.raises(TokensError, match=message) as error:
        TokenStore.load(path)
    assert str(path) in str(error.value)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(TokensError, match="cannot read tokens file"):
        TokenStore.load(tmp_path / "absent.toml")
