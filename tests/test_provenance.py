import shutil
import subprocess

from torchrl_multicalf.provenance import PACKAGE_DIR, package_tree_sha256, source_state


def test_tree_hash_sees_every_module(tmp_path):
    tree = tmp_path / "torchrl_multicalf"
    shutil.copytree(PACKAGE_DIR, tree, ignore=shutil.ignore_patterns("__pycache__"))
    before = package_tree_sha256(tree)
    assert before == package_tree_sha256(PACKAGE_DIR)  # the same code, another place
    # an env module, not only the rule's files: the cart-pole's reset centre once changed the cells uncommitted
    target = tree / "envs" / "cartpole_swing_up.py"
    target.write_text(target.read_text() + "\n# changed\n")
    assert package_tree_sha256(tree) != before


def test_source_state_in_a_checkout(tmp_path):
    tree = tmp_path / "repo" / "pkg"
    tree.mkdir(parents=True)
    (tree / "a.py").write_text("x = 1\n")
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run([*git, "init", "-q"], cwd=tree.parent, check=True)
    subprocess.run([*git, "add", "."], cwd=tree.parent, check=True)
    subprocess.run([*git, "commit", "-qm", "c"], cwd=tree.parent, check=True)
    clean = source_state(tree)
    assert len(clean["head"]) == 40 and clean["changed_from_head"] == []
    (tree / "a.py").write_text("x = 2\n")
    (tree / "b.py").write_text("y = 1\n")
    dirty = source_state(tree)
    assert dirty["changed_from_head"] == ["pkg/a.py", "pkg/b.py"] and dirty["head"] == clean["head"]
    assert dirty["package_sha256"] != clean["package_sha256"]


def test_source_state_outside_git(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    state = source_state(tmp_path)
    assert state["head"] is None and state["changed_from_head"] is None and len(state["package_sha256"]) == 64
