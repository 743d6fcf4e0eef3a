from glob import glob

from setuptools import find_packages, setup

package_name = "bathy_lc_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    package_data={package_name: ["data/*.safetensors", "data/*.json", "data/*.md", "data/*.png", "data/*.npz", "data/dem/*.npz", "data/dem/*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch_scripts/*.launch.py")),
        ("share/" + package_name + "/params", glob("launch_scripts/params/*.yaml")),
        ("share/" + package_name + "/viz", glob("launch_scripts/viz/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="bathy_lc_ros maintainers",
    maintainer_email="maintainers@bathy-lc.org",
    description="Learned loop-closure detection for bathymetric SLAM (ROS 2 Jazzy).",
    license="BSD-3-Clause",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "submap_builder = bathy_lc_ros.nodes.submap_builder:main",
            "detector = bathy_lc_ros.nodes.detector:main",
            "backend = bathy_lc_ros.nodes.backend:main",
            "bathy-lc = bathy_lc_ros.cli:main",
        ],
    },
)
