"""catkin's entry point: `catkin_python_setup()` reads this. pip uses pyproject.toml."""
from setuptools import setup

try:  # catkin_pkg is present in a catkin build; pip installs do not need it.
    from catkin_pkg.python_setup import generate_distutils_setup
except ImportError:  # pragma: no cover - plain pip
    def generate_distutils_setup(**kwargs):
        return kwargs

setup(**generate_distutils_setup(
    packages=['stair_detector', 'stair_detector.io', 'stair_detector.simulate',
              'stair_detector.ros', 'stair_detector.cli'],
    package_dir={'': 'src'},
    version='0.1.0',
))
