import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'ftsm_crane_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
    ],
    install_requires=['setuptools', 'numpy', 'numba', 'PyYAML', 'rosbags', 'mcap'],
    zip_safe=True,
    maintainer='ftsm_crane maintainers',
    maintainer_email='maintainers@users.noreply.ftsmcrane.example',
    description=(
        "Hierarchical fast-terminal sliding-mode controller (FTSM/TSM/SMC) for a gantry crane: the "
        "crane model, control laws, references, calibration, the controller node and the recorder."
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ftsm_controller = ftsm_crane_control.nodes.controller_node:main',
            'crane_recorder = ftsm_crane_control.nodes.recorder_node:main',
        ],
    },
)
