"""Install lipcap as one namespace over the design card's top-level folders.

``package_dir`` maps ``lipcap.host`` → ``host/`` and so on, so no generic
``host`` or ``calibration`` package lands in site-packages.
"""
from setuptools import setup

SUBPACKAGES = ["host", "calibration", "hil_sim", "firmware_pipeline", "puppet", "link"]

setup(
    name="lipcap",
    version="0.1.0",
    description="Head-mounted mouth camera to live puppet: lip contour extraction, "
    "PCA shape model and cross-subject animation (OAK / DepthAI)",
    python_requires=">=3.10",
    packages=["lipcap"] + [f"lipcap.{p}" for p in SUBPACKAGES],
    package_dir={"lipcap": "lipcap", **{f"lipcap.{p}": p for p in SUBPACKAGES}},
    package_data={"lipcap.hil_sim": ["recordings/*/*.json*", "recordings/*/frames/*",
                                    "recordings/*/masks/*", "footage/*.json"],
                  "lipcap.puppet": ["characters/*.npz"]},
    install_requires=[
        "numpy>=2.0,<3",
        "opencv-contrib-python-headless==5.1.0.95",
        "depthai==3.12.0",
        "pyserial==3.5",
        "moderngl==5.13.0",
        "glfw>=2.6",
        "tqdm>=4.60",
        "matplotlib>=3.8",
        "pygltflib>=1.16,<1.17",
        # EXT_meshopt_compression; its only release needs Python 3.11 (without it such files are refused)
        "meshopt==0.1.0; python_version >= '3.11'",
        # OSC output to VRCFaceTracking / VMC / Babble receivers (lipcap run --osc)
        "python-osc>=1.9,<2",
        # lipcap batch: one task per recording on a Dask cluster; tables as Parquet
        "dask[distributed]>=2024.8",
        "pyarrow>=16",
        # compiled loops for the per-frame vision steps (host/kernels.py)
        "numba>=0.61,<0.69",
    ],
    extras_require={
        "dev": [
            "pytest>=8",
            "pytest-timeout>=2.2",
            "hypothesis>=6.100",
            "scipy>=1.11",
            "scikit-learn>=1.4",
        ],
    },
    entry_points={"console_scripts": ["lipcap=lipcap.cli:main"]},
)
