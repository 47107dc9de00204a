"""ament_python package definition of prior_slam.

Dependencies are pinned in requirements.txt (for pip) and declared in package.xml (for rosdep);
install_requires stays empty so `colcon build` on a Jazzy machine does not reach for PyPI.
"""
from glob import glob

from setuptools import find_packages, setup

from prior_slam.nodes import NODES

PACKAGE = 'prior_slam'


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', sorted(glob('config/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='prior_slam maintainers',
    maintainer_email='maintainers@prior-slam.invalid',
    description='Occupancy-grid FastSLAM that starts from the building floor plan.',
    license='BSD-3-Clause',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            *(f'{node} = {PACKAGE}.nodes.entry:{node}' for node in NODES),
            f'prior-slam = {PACKAGE}.cli:main',
        ],
    },
)
