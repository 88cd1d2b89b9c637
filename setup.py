"""Installs sb3_invariant_mbrl. On machines without a GPU, `scripts/install.sh` picks a CPU build of torch first."""

from pathlib import Path

from setuptools import find_packages, setup

here = Path(__file__).parent
#: The learning evidence's statistics (benchmarks/evidence_report.py: IQM, bootstrap intervals, profiles). rliable 1.2
#: needs arch<8, and arch 7 does not import beside pandas 3: hence the pandas cap that comes with it.
EVIDENCE = ["rliable>=1.2", "pandas>=1.5,<3"]

setup(
    name="sb3_invariant_mbrl",
    version="0.1.0",
    description="Model-invariant world models for model-based RL (SAC-SVG) in the Stable-Baselines3 ecosystem",
    long_description=(here / "README.md").read_text(encoding="utf-8") if (here / "README.md").exists() else "",
    long_description_content_type="text/markdown",
    license="MIT",
    # zoo_hyperparams/ (top level, where rl-zoo users look) also ships inside the package for installed use
    packages=[*find_packages(include=["sb3_invariant_mbrl", "sb3_invariant_mbrl.*"]), "sb3_invariant_mbrl.zoo.hyperparams"],
    package_dir={"sb3_invariant_mbrl.zoo.hyperparams": "zoo_hyperparams"},
    package_data={"sb3_invariant_mbrl": ["py.typed"], "sb3_invariant_mbrl.zoo.hyperparams": ["*.yml"]},
    python_requires=">=3.10",
    install_requires=[
        "stable-baselines3>=2.4.0,<3",
        "sb3-contrib>=2.4.0,<3",
        "rl_zoo3>=2.4.0,<3",
        "gymnasium[mujoco]>=0.29.1,<2",
        "mujoco>=3.0,<5",
        "torch>=2.3,<3",
        "tensorboard>=2.10,<3",
        "numpy>=1.24,<3",
        "scipy>=1.10",
        "pandas>=1.5",
        "matplotlib>=3.7,<4",
        "tqdm>=4.60",
        "rich>=12",
        "pyyaml>=6",
        "requests>=2",  # rl-zoo3's enjoy imports it without depending on it
    ],
    extras_require={
        "tests": [
            "pytest>=7",
            "ruff==0.17.7",  # pinned: another version formats differently, and scripts/test.sh checks the format
            "causalicp>=0.1.1",
            "nbclient>=0.8",
            "nbformat>=5.7",
            "ipykernel>=6",
            "optuna>=3",
            "seaborn>=0.12",
            "submitit>=1.5",
            "minari[hdf5]>=0.5,<0.6",
            *EVIDENCE,
        ],
        # the learning evidence's statistics (benchmarks/evidence_report.py: IQM, bootstrap intervals, profiles)
        "evidence": EVIDENCE,
        # Minari datasets in the offline commands; hdf5 storage only, no jax (minari[create] is not needed)
        "minari": ["minari[hdf5]>=0.5,<0.6"],
        "notebooks": ["nbclient>=0.8", "nbformat>=5.7", "ipykernel>=6", "jupyterlab>=4"],
        "cluster": ["submitit>=1.5"],
        "plots": ["seaborn>=0.12"],  # rl-zoo3's plotting commands
    },
    entry_points={
        "console_scripts": [
            "sb3-invariant-zoo=sb3_invariant_mbrl.zoo.__main__:main",
            "sb3-model-error=sb3_invariant_mbrl.offline.cli:main",
        ]
    },
    classifiers=[
        "License :: OSI Approved :: MIT License",
        "Programming Language :: Python :: 3",
        "Topic :: Scientific/Engineering :: Artificial Intelligence",
    ],
)
