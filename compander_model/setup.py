"""compander_model: plain pip-installable Python package, also built by colcon as an ament_python package."""

from setuptools import find_namespace_packages, setup

package_name = "compander_model"

setup(
    name=package_name,
    version="0.1.0",
    description="Coupled 20-DOF lateral-torsional rotor-gear model of an LNG re-liquefaction compander",
    license="Apache-2.0",
    python_requires=">=3.10",
    # compander_model.data (the parameter TOML files) is listed as a package so that its data files install.
    packages=find_namespace_packages(include=[package_name, package_name + ".*"], exclude=["*.__pycache__"]),
    package_data={package_name + ".data": ["*.toml"]},
    include_package_data=True,
    # Installed relative to the prefix: the ament index marker and package.xml make this a ROS package too.
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["numpy>=1.26", "scipy>=1.11"],
    # threadpoolctl keeps BLAS single-threaded inside the model's small products (10-20x on a busy machine);
    # the bag room (compander_model.rosbag2, compander_model.bag: reading / writing bags without ROS) needs mcap,
    # its chunk codecs zstandard and lz4, and PyYAML for metadata.yaml.
    # dataset: Dask distributed runs the scenario specs, Zarr v3 stores the waveforms, pyarrow the Parquet labels,
    # tqdm the progress bar (README "Datasets" says why each); matplotlib draws the figures of
    # `compander-model report` (compander_model.report).
    extras_require={
        "fast": ["threadpoolctl"],
        "bag": ["mcap", "zstandard", "lz4", "pyyaml"],
        "dataset": ["dask[distributed]>=2024.8", "zarr>=3.1,<3.2", "pyarrow>=15", "tqdm"],
        "plot": ["matplotlib"],
    },
    zip_safe=False,
    maintainer="compander-sim developers",
    maintainer_email="compander-sim@example.com",
    entry_points={
        "console_scripts": [
            "compander-model = compander_model.__main__:main",
        ],
    },
)
