from fieldrig.cli import main
from fieldrig.service.auth import TokenStore


def test_token_is_printed_once_and_only_its_digest_stored(tmp_path, capsys):
    tokens = tmp_path / "tokens.toml"
    assert main(["token", str(tokens), "--name", "bunker", "--role", "operator"]) == 0
    assert main(["token", str(tokens), "--name", "laptop", "--role", "viewer"]) == 0
    first, second = capsys.readouterr().out.split()
    text = tokens.read_text()
    assert first not in text and second not in text
    store = TokenStore.load(tokens)
    assert store.identify(first).role == "operator" and store.identify(second).name == "laptop"
    assert store.identify("guess") is None
    assert tokens.stat().st_mode & 0o077 == 0


def test_token_refuses_a_broken_file(tmp_path, capsys):
    tokens = tmp_path / "tokens.toml"
    tokens.write_text("[[token]]\nname = 'x'\nrole = 'admin'\nsha256 = 'ab'\n")
    assert main(["token", str(tokens), "--name", "y", "--role", "viewer"]) == 1
    assert "token[0] ('x')" in capsys.readouterr().err
