"""Build the ROS 2 ``crtk_msgs`` package (OperatingState, StringStamped) into this Python's prefix.

``crtk_msgs`` is on neither PyPI nor Debian. The ``ros-jazzy-*`` wheels ship the rosidl generators,
the headers and the libraries of the packages it depends on (std_msgs, builtin_interfaces), so this
script writes the two ``.msg`` definitions of the CRTK specification, runs the generators as Python
functions (the ``rosidl`` command finds its extensions twice in those wheels and refuses), and
compiles the generated C/C++ with the system's ``cc``/``c++`` straight into the ROS 2 prefix
(:func:`spm_builtins.backends.dvrk.ros2.env.prefix`): the libraries into ``<prefix>/lib`` (where
rclpy's typesupport look-up finds them through ``LD_LIBRARY_PATH``), the Python package into its
site-packages, the ament index entry into ``<prefix>/share``. No CMake: the wheels' CMake files carry their build machine's paths.

Run by ``make ros2``: ``python -m spm_builtins.backends.dvrk.ros2.crtk_build`` (``--force`` rebuilds).
Exit 0 built or already there, 1 a step failed (its command and output are printed).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from spm.backend import BackendError

PACKAGE = "crtk_msgs"
MESSAGES = {
    "OperatingState": "std_msgs/Header header\nstring state\nbool is_homed\nbool is_busy\n",
    "StringStamped": "std_msgs/Header header\nstring string\n",
}
"""The CRTK message definitions (crtk_msgs 1.x): the fields a dVRK publishes and reads."""
DEPENDENCIES = ("std_msgs", "builtin_interfaces")
TYPESUPPORTS = ("rosidl_typesupport_c", "rosidl_typesupport_fastrtps_c", "rosidl_typesupport_introspection_c")


class BuildError(RuntimeError):
    pass


def _prefix() -> Path:
    """The ROS 2 prefix (``make ros2``'s ``<venv>/ros2``, or this environment's own)."""
    from spm_builtins.backends.dvrk.ros2 import env

    return env.activate() or Path(sys.prefix)


def _site_packages() -> Path:
    from spm_builtins.backends.dvrk.ros2 import env

    return env.site_packages(_prefix())


def installed() -> bool:
    """The package's Python module and its typesupport libraries are in this prefix."""
    lib = _prefix() / "lib"
    pkg = _site_packages() / PACKAGE
    needed = [lib / f"lib{PACKAGE}__{kind}.so" for kind in ("rosidl_generator_c", "rosidl_generator_py", *TYPESUPPORTS)]
    needed += [pkg / "msg" / "_operating_state.py", pkg / "msg" / "_string_stamped.py"]
    return all(p.is_file() for p in needed) and any(pkg.glob(f"{PACKAGE}_s__rosidl_typesupport_c.*.so"))


def generate(work: Path) -> Path:
    """Write the .msg files, convert them to .idl and run the C, typesupport and Python generators
    into ``work/out/<generator>``; returns ``work/out``."""
    os.environ.setdefault("AMENT_PREFIX_PATH", str(_prefix()))
    from rosidl_adapter import convert_to_idl
    from rosidl_generator_c.cli import GenerateC
    from rosidl_generator_py.cli import GeneratePython
    from rosidl_typesupport_c.cli import GenerateCTypesupport
    from rosidl_typesupport_fastrtps_c.cli import GenerateFastRTPSCTypesupport
    from rosidl_typesupport_introspection_c.cli import GenerateIntrospectionCTypesupport

    src, idl, out = work / "src", work / "idl", work / "out"
    (src / "msg").mkdir(parents=True)
    files = []
    for name, text in MESSAGES.items():
        (src / "msg" / f"{name}.msg").write_text(text)
        convert_to_idl(src, PACKAGE, Path("msg") / f"{name}.msg", idl)
        files.append(f"{idl}:msg/{name}.idl")
    include = [str(_prefix() / "share")]
    for cls, name in ((GenerateC, "c"), (GenerateCTypesupport, "typesupport_c"), (GenerateFastRTPSCTypesupport, "fastrtps_c"), (GenerateIntrospectionCTypesupport, "introspection_c")):
        cls(name).generate(PACKAGE, files, include, output_path=out / name)
    GeneratePython("py", typesupport_implementations=list(TYPESUPPORTS)).generate(PACKAGE, files, include, output_path=out / "py")
    (out / "c" / "msg" / f"{PACKAGE}.json").unlink(missing_ok=True)
    return out


def _headers(out: Path, work: Path) -> Path:
    """One include tree ``work/include/crtk_msgs/msg/...`` of every generator's headers."""
    root = work / "include"
    for gen in ("c", "fastrtps_c", "introspection_c"):
        for h in (out / gen).rglob("*.h"):
            dest = root / PACKAGE / h.relative_to(out / gen)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(h, dest)
    return root


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd)}\n{proc.stdout}{proc.stderr}")


def compile_all(out: Path, work: Path) -> None:
    """Compile the generated sources into the prefix's lib/ and site-packages/crtk_msgs."""
    import numpy

    prefix, lib = _prefix(), _prefix() / "lib"
    inc_root = prefix / "include"
    includes = [f"-I{_headers(out, work)}", f"-I{inc_root}"] + [f"-I{d}" for d in sorted(inc_root.iterdir()) if d.is_dir()]
    includes += [f"-I{sysconfig.get_paths()['include']}", f"-I{numpy.get_include()}"]
    rpath_lib = ["-Wl,-rpath,$ORIGIN"]
    common = ["-O2", "-fPIC", "-shared", "-w", *includes, f"-L{lib}"]
    cc, cxx = os.environ.get("CC", "cc"), os.environ.get("CXX", "c++")
    dep = lambda kind: [f"-l{d}__{kind}" for d in DEPENDENCIES]
    name = lambda kind: str(lib / f"lib{PACKAGE}__{kind}.so")
    # each library's soname is its file name: rcutils dlopens the typesupport libraries by that
    # name, which a library preloaded by :func:`~spm_builtins.backends.dvrk.ros2.env.activate` answers
    gen_c = sorted(str(p) for p in (out / "c" / "msg" / "detail").glob("*.c"))
    _run([cc, *common, *gen_c, "-o", name("rosidl_generator_c"), f"-Wl,-soname,lib{PACKAGE}__rosidl_generator_c.so", *rpath_lib, *dep("rosidl_generator_c"), "-lrosidl_runtime_c", "-lrcutils"])
    own = [f"-l{PACKAGE}__rosidl_generator_c"]
    intro = sorted(str(p) for p in (out / "introspection_c").rglob("*.c"))
    _run([
        cc, *common, *intro, "-o", name("rosidl_typesupport_introspection_c"), f"-Wl,-soname,lib{PACKAGE}__rosidl_typesupport_introspection_c.so", *rpath_lib,
        *own, *dep("rosidl_typesupport_introspection_c"), "-lrosidl_typesupport_introspection_c", "-lrosidl_runtime_c",
    ])
    fast = sorted(str(p) for p in (out / "fastrtps_c").rglob("*.cpp"))
    _run([
        cxx, "-std=c++17", *common, *fast, "-o", name("rosidl_typesupport_fastrtps_c"), f"-Wl,-soname,lib{PACKAGE}__rosidl_typesupport_fastrtps_c.so",
        *rpath_lib, *own, *dep("rosidl_typesupport_fastrtps_c"), *dep("rosidl_generator_c"), "-lrosidl_typesupport_fastrtps_c",
        "-lrosidl_typesupport_fastrtps_cpp", "-lfastcdr", "-lrosidl_runtime_c", "-lrcutils",
    ])
    disp = sorted(str(p) for p in (out / "typesupport_c").rglob("*.cpp"))
    _run([
        cxx, "-std=c++17", *common, *disp, "-o", name("rosidl_typesupport_c"), f"-Wl,-soname,lib{PACKAGE}__rosidl_typesupport_c.so", *rpath_lib, *own,
        "-lrosidl_typesupport_c", "-lrosidl_runtime_c", "-lrcpputils", "-lrcutils",
    ])
    conv = sorted(str(p) for p in (out / "py" / "msg").glob("*_s.c"))
    _run([
        cc, *common, *conv, "-o", name("rosidl_generator_py"), f"-Wl,-soname,lib{PACKAGE}__rosidl_generator_py.so", *rpath_lib, *own,
        f"-l{PACKAGE}__rosidl_typesupport_c", *dep("rosidl_generator_py"), *dep("rosidl_generator_c"), "-lrosidl_runtime_c", "-lrcutils",
    ])
    pkg = _site_packages() / PACKAGE
    if pkg.exists():
        shutil.rmtree(pkg)
    (pkg / "msg").mkdir(parents=True)
    for py in (out / "py" / "msg").glob("*.py"):
        shutil.copy2(py, pkg / "msg" / py.name)
    (pkg / "__init__.py").write_text('"""crtk_msgs for ROS 2, built by spm_builtins.backends.dvrk.ros2.crtk_build."""\n')
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    rpath_ext = [f"-Wl,-rpath,{lib}"]
    for ts in TYPESUPPORTS:
        _run([
            cc, *common, str(out / "py" / f"_{PACKAGE}_s.ep.{ts}.c"), "-o", str(pkg / f"{PACKAGE}_s__{ts}{suffix}"), *rpath_ext,
            f"-l{PACKAGE}__rosidl_generator_py", f"-l{PACKAGE}__{ts}", *own, "-lrosidl_runtime_c",
        ])
    index = prefix / "share" / "ament_index" / "resource_index"
    for kind in ("packages", "rosidl_interfaces"):
        (index / kind).mkdir(parents=True, exist_ok=True)
    (index / "packages" / PACKAGE).write_text("")
    (index / "rosidl_interfaces" / PACKAGE).write_text("".join(f"msg/{m}.idl\n" for m in MESSAGES))
    share = prefix / "share" / PACKAGE / "msg"
    share.mkdir(parents=True, exist_ok=True)
    for name_, text in MESSAGES.items():
        (share / f"{name_}.msg").write_text(text)


def build(force: bool = False) -> bool:
    """Build unless already installed (``force``: always); returns True when it built."""
    if installed() and not force:
        return False
    with tempfile.TemporaryDirectory(prefix="crtk_msgs-") as tmp:
        work = Path(tmp)
        compile_all(generate(work), work)
    return True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="build crtk_msgs for ROS 2 into this Python's prefix")
    p.add_argument("--force", action="store_true", help="rebuild even when installed")
    args = p.parse_args(argv)
    try:
        built = build(args.force)
    except (ImportError, BackendError) as exc:
        print(f"crtk_build: the ROS 2 wheels are not installed for {sys.executable} ({exc}); run `make ros2`", file=sys.stderr)
        return 1
    except BuildError as exc:
        print(f"crtk_build: a compile step failed:\n{exc}", file=sys.stderr)
        return 1
    print(f"crtk_msgs for ROS 2: {'built into' if built else 'already in'} {_prefix()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
