import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'ftsm_crane_bridge'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.py')),
        # the C firmware: firmware.py compiles these for software-in-the-loop runs when installed
        (os.path.join('share', package_name, 'firmware'), glob('firmware/*.[ch]') + ['firmware/README.md']),
        (os.path.join('share', package_name, 'firmware', 'test'), glob('firmware/test/*.c')),
    ],
    install_requires=['setuptools', 'pyserial'],
    zip_safe=True,
    maintainer='ftsm_crane maintainers',
    maintainer_email='maintainers@users.noreply.ftsmcrane.example',
    description=(
        "Serial bridge between the crane topics and the crane's microcontroller, and the C99 "
        "firmware side of the protocol."
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'serial_bridge = ftsm_crane_bridge.nodes.bridge_node:main',
        ],
    },
)
