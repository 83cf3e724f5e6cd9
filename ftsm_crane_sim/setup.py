import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'ftsm_crane_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.py')),
        (os.path.join('share', package_name, 'urdf'), glob('urdf/*.urdf')),
        (os.path.join('share', package_name, 'plotjuggler'), glob('plotjuggler/*.xml')),
    ],
    install_requires=['setuptools', 'numpy', 'numba', 'PyYAML', 'scipy', 'matplotlib', 'rosbags'],
    zip_safe=True,
    maintainer='ftsm_crane maintainers',
    maintainer_email='maintainers@users.noreply.ftsmcrane.example',
    description=(
        "Gantry crane simulator: plant with friction, deadband and sensor models, the simulator "
        "node, the virtual microcontroller and the ftsm-crane command-line tool."
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ftsm-crane = ftsm_crane_sim.tools.cli:main',
            'crane_sim = ftsm_crane_sim.nodes.sim_node:main',
            'virtual_mcu = ftsm_crane_sim.nodes.virtual_mcu:main',
        ],
    },
)
