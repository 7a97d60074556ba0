"""`cmake --install` puts the package where Debian's interpreter imports it from (with
PYTHONPATH for a prefix other than /usr and /usr/local), plotting module included."""

import os
import subprocess
import sys

import pytest

BUILD = os.environ.get("PERRON_BUILD_DIR")
CMAKE = os.environ.get("PERRON_CMAKE", "cmake")


@pytest.mark.skipif(not BUILD, reason="PERRON_BUILD_DIR not set (ctest sets it)")
def test_the_installed_package_imports_and_plots(tmp_path):
    prefix = tmp_path / "prefix"
    subprocess.run([CMAKE, "--install", BUILD, "--prefix", str(prefix)], check=True,
                   capture_output=True, timeout=120)
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = prefix / "lib" / version / "dist-packages"
    assert (site / "perron" / "__init__.py").is_file()
    assert (site / "perron" / "perron_plot.py").is_file()
    env = dict(os.environ, PYTHONPATH=str(site), MPLBACKEND="Agg")
    code = ("import perron, sys; r = perron.simulate(traces=False); "
            "print(perron.__file__); print(perron._plot_script())")
    p = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    package_file, plot_script = p.stdout.split()
    assert package_file.startswith(str(site)) and plot_script.startswith(str(site))
