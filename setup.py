"""Package discovery for the three source folders (metadata lives in pyproject.toml).

The repository keeps the given top-level layout (vsd/, drivers/, sim_drivers/), but the
installed import paths are vsd, vsd.drivers and vsd.sim_drivers, so nothing generic lands in
site-packages.  setuptools cannot express "find packages under these roots with these
prefixes" in pyproject.toml alone, hence this file.
"""

from setuptools import find_packages, setup

# configs/ (example configs, cases, zenoh files, the systemd unit) ships as data: vsd.shipped
# finds them by name from any install.
ROOTS = {"vsd": "vsd", "vsd.drivers": "drivers", "vsd.sim_drivers": "sim_drivers", "vsd.configs": "configs"}

packages = []
package_dir = {}
for import_name, folder in ROOTS.items():
    packages.append(import_name)
    package_dir[import_name] = folder
    for sub in find_packages(folder):
        packages.append(f"{import_name}.{sub}")

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={"": ["*.toml", "*.json", "*.png", "*.json5"],
                  "vsd.configs": ["*.service", "cases/*.toml", "zenoh/*.json5", "zenoh/*.txt", "zenoh/*.md",
                                  "plant/*.json5", "plant/*.txt"]},
    include_package_data=True,
)
