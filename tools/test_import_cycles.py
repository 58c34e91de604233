"""The import-circle check finds circles through `use` and inline paths,
ignores test modules and comments, and passes an acyclic crate."""
import importlib.util
from pathlib import Path

spec = importlib.util.spec_from_file_location(
    "import_cycles", Path(__file__).with_name("import_cycles.py"))
ic = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ic)


def crate(tmp_path, files):
    for name, text in files.items():
        f = tmp_path / "src" / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return str(tmp_path)


def test_circle_through_use_and_inline_path(tmp_path, capsys):
    root = crate(tmp_path, {
        "lib.rs": "pub mod a; pub mod b;",
        "a.rs": "use crate::{b::B, a::X};\npub struct A;",
        "b/mod.rs": "pub struct B(crate::a::A);",
    })
    assert ic.main([root]) == 1
    out = capsys.readouterr().out
    assert "import circle between modules of crate: a, b" in out
    assert "a -> b" in out and "b -> a" in out


def test_tests_and_comments_do_not_count(tmp_path):
    root = crate(tmp_path, {
        "lib.rs": "pub mod a; pub mod b;",
        "a.rs": "use crate::b::B;\n",
        "b.rs": ("// see crate::a::A\n/// [`crate::a::A`]\npub struct B;\n"
                 "#[cfg(test)]\nmod tests {\n    use crate::a::A;\n    fn f() { { } }\n}\n"),
    })
    assert ic.main([root]) == 0


def test_longer_circle(tmp_path):
    root = crate(tmp_path, {
        "a.rs": "use crate::b::X;", "b.rs": "use crate::c::X;", "c.rs": "use crate::a::X;",
    })
    assert ic.main([root]) == 1


def test_nested_circle_through_super(tmp_path, capsys):
    root = crate(tmp_path, {
        "lib.rs": "pub mod k;",
        "k/mod.rs": "pub mod x; pub mod y;",
        "k/x.rs": "use super::y::Y;",
        "k/y/mod.rs": "pub mod z;",
        "k/y/z.rs": "use crate::k::x::X;",
    })
    assert ic.main([root]) == 1
    assert "modules of crate::k: x, y" in capsys.readouterr().out


def test_parent_items_are_not_siblings(tmp_path):
    root = crate(tmp_path, {
        "k/mod.rs": "pub mod x; pub struct T;",
        "k/x.rs": "use super::T; use crate::k::T as U;",
    })
    assert ic.main([root]) == 0
