"""Install the header-only build dependencies into PREFIX: Eigen (with its CMake package) and the
Ceres Solver headers that TinySolver needs, including the two that Ceres generates when it is
configured (ceres/internal/config.h, export.h). Nothing is compiled and no library is installed:
optistrain uses only Ceres' header-only TinySolver.

For build machines without system packages for them: cibuildwheel's manylinux containers and its
macOS and Windows runners (``before-all`` in pyproject.toml). Debian/Ubuntu machines use
``libeigen3-dev libceres-dev`` instead (scripts/install.sh). Needs CMake and a C++ compiler (Ceres'
configure step probes it) and, unless both sources are given, network access.

Usage: python scripts/fetch_headers.py PREFIX [--eigen-source DIR] [--ceres-source DIR]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tarfile
import tempfile
import urllib.request
from pathlib import Path

EIGEN_URL = "https://gitlab.com/libeigen/eigen/-/archive/3.4.0/eigen-3.4.0.tar.gz"
# 2.2 is the last release without an Abseil dependency; TinySolver is unchanged since 2.0.
CERES_URL = "http://ceres-solver.org/ceres-solver-2.2.0.tar.gz"
# Ceres' options that keep its configure step from looking for libraries we do not link.
CERES_CONFIGURE = ["-DMINIGLOG=ON", "-DGFLAGS=OFF", "-DSUITESPARSE=OFF", "-DLAPACK=OFF", "-DUSE_CUDA=OFF",
                   "-DBUILD_TESTING=OFF", "-DBUILD_EXAMPLES=OFF", "-DBUILD_BENCHMARKS=OFF",
                   "-DBUILD_DOCUMENTATION=OFF", "-DPROVIDE_UNINSTALL_TARGET=OFF"]


def unpack(url: str, work: Path) -> Path:
    """Download a source archive and return the one folder it unpacks to."""
    archive = work / url.rsplit("/", 1)[1]
    print(f"fetch_headers: downloading {url}", flush=True)
    with urllib.request.urlopen(url, timeout=300) as response, open(archive, "wb") as fh:
        shutil.copyfileobj(response, fh)
    out = work / (archive.name + ".d")
    with tarfile.open(archive) as tar:
        if hasattr(tarfile, "data_filter"):
            tar.extractall(out, filter="data")
        else:  # Python < 3.12 without the backported filter
            tar.extractall(out)
    (folder,) = out.iterdir()
    return folder


def cmake(*args: str) -> None:
    print("fetch_headers: cmake " + " ".join(args), flush=True)
    subprocess.run(["cmake", *args], check=True)


def install_eigen(source: Path, prefix: Path, work: Path) -> None:
    # Header-only: configure + install copies the headers and the Eigen3 CMake package.
    build = work / "eigen-build"
    cmake("-S", str(source), "-B", str(build), f"-DCMAKE_INSTALL_PREFIX={prefix}", "-DBUILD_TESTING=OFF",
          "-DEIGEN_BUILD_DOC=OFF", "-DEIGEN_BUILD_PKGCONFIG=OFF",
          "-DCMAKE_POLICY_VERSION_MINIMUM=3.5")  # CMake 4 refuses older Eigen releases' minimum otherwise
    cmake("--install", str(build))


def install_ceres_headers(source: Path, prefix: Path, work: Path) -> None:
    build = work / "ceres-build"
    cmake("-S", str(source), "-B", str(build), f"-DCMAKE_PREFIX_PATH={prefix}", *CERES_CONFIGURE)
    include = prefix / "include"
    shutil.copytree(source / "include" / "ceres", include / "ceres", dirs_exist_ok=True)
    generated = sorted((build / "include" / "ceres" / "internal").glob("*.h"))
    names = {p.name for p in generated}
    if not {"config.h", "export.h"} <= names:
        sys.exit(f"fetch_headers: Ceres' configure step did not generate config.h and export.h (got {sorted(names)})")
    for header in generated:
        shutil.copy2(header, include / "ceres" / "internal" / header.name)
    if not (include / "ceres" / "tiny_solver.h").is_file():
        sys.exit(f"fetch_headers: {include / 'ceres' / 'tiny_solver.h'} is missing after the copy")
    print(f"fetch_headers: Ceres headers in {include / 'ceres'}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("prefix", type=Path, help="install prefix (headers go to PREFIX/include)")
    parser.add_argument("--eigen-source", type=Path, help="an unpacked Eigen source tree instead of downloading one")
    parser.add_argument("--ceres-source", type=Path, help="an unpacked Ceres source tree instead of downloading one")
    args = parser.parse_args(argv)
    prefix = args.prefix.resolve()
    with tempfile.TemporaryDirectory(prefix="optistrain-headers-") as tmp:
        work = Path(tmp)
        install_eigen(args.eigen_source or unpack(EIGEN_URL, work), prefix, work)
        install_ceres_headers(args.ceres_source or unpack(CERES_URL, work), prefix, work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
