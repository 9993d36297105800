"""Choosing a working libLLVM before Dr.Jit starts, and the backend state."""

import pytest

from drskel.runtime import backend


def touch(folder, name):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_bytes(b"")
    return folder / name


@pytest.mark.parametrize(
    "name, major",
    [("libLLVM-15.so", 15), ("libLLVM-19.so.1", 19), ("libLLVM.so.23.1", 23), ("libLLVM-14.0.6.so.1", 14), ("libLLVM.so", None)],
)
def test_version_from_file_name(name, major):
    assert backend.llvm_major_from_name(name) == major


def test_newest_system_llvm_wins_and_15_is_never_chosen(tmp_path):
    system = tmp_path / "usr/lib/x86_64-linux-gnu"
    touch(system, "libLLVM-15.so.1")
    touch(system, "libLLVM-14.so")
    newest = touch(system, "libLLVM-19.so.1")
    touch(system, "libLLVM-17.so")
    pip = tmp_path / "venv/lib"
    touch(pip, "libLLVM.so.23.1")
    choice = backend.find_libllvm(environ={}, system_dirs=[system], pip_dirs=[pip])
    assert (choice.path, choice.major, choice.source) == (newest, 19, "system")


def test_pip_llvm_used_when_the_system_has_only_old_ones(tmp_path):
    system = tmp_path / "usr/lib"
    touch(system, "libLLVM-15.so")
    touch(system, "libLLVM-16.so.1")
    wheel = touch(tmp_path / "venv/lib", "libLLVM.so.23.1")
    choice = backend.find_libllvm(environ={}, system_dirs=[system], pip_dirs=[tmp_path / "venv/lib"])
    assert (choice.path, choice.major, choice.source) == (wheel, 23, "pip")


def test_debian_versioned_tree(tmp_path):
    lib = touch(tmp_path / "usr/lib/llvm-19/lib", "libLLVM.so")
    touch(tmp_path / "usr/lib/llvm-15/lib", "libLLVM.so")
    choice = backend.find_libllvm(environ={}, system_dirs=[tmp_path / "usr/lib"], pip_dirs=[])
    assert (choice.path, choice.major) == (lib, 19)


def test_user_setting_is_respected(tmp_path):
    touch(tmp_path, "libLLVM-19.so")
    choice = backend.find_libllvm(environ={"DRJIT_LIBLLVM_PATH": "/opt/llvm/libLLVM.so"}, system_dirs=[tmp_path], pip_dirs=[])
    assert (str(choice.path), choice.source) == ("/opt/llvm/libLLVM.so", "env")


def test_nothing_suitable(tmp_path):
    touch(tmp_path, "libLLVM-15.so")
    assert backend.find_libllvm(environ={}, system_dirs=[tmp_path], pip_dirs=[tmp_path]) is None


def test_the_error_names_both_fixes():
    assert "karellen-llvm-core" in backend.LLVM_HELP and "libllvm19" in backend.LLVM_HELP


def test_active_backend_uses_a_working_llvm(active_backend):
    import drjit as dr

    if active_backend.name == "llvm":
        assert dr.detail.llvm_version()[0] >= backend.MIN_LLVM_MAJOR
        # min/max abort the process with LLVM 15/16: this line is the real proof.
        assert dr.maximum(active_backend.ad.Float(1.0, 3.0), 2.0).numpy().tolist() == [2.0, 3.0]


def test_init_validates_arguments():
    with pytest.raises(ValueError, match="backend"):
        backend.init("metal")
    with pytest.raises(ValueError, match="threads"):
        backend.init("llvm", threads=0)
