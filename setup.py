"""ament_python package hvts_ros (colcon build; ros2 run hvts_ros <node>)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'hvts_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['fastdds_profiles.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'LICENSE']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='hvts_ros maintainers',
    maintainer_email='hvts-ros-maintainers@users.noreply.github.com',
    description='Camless electro-hydraulic valve train emulator for ROS 2 Jazzy',
    license='Apache-2.0',
    license_files=['LICENSE'],
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'crank_node = hvts_ros.nodes.crank_node:main',
            'ecu_node = hvts_ros.nodes.ecu_node:main',
            'plant_node = hvts_ros.nodes.plant_node:main',
            'plant_container = hvts_ros.nodes.plant_container:main',
            'recorder_node = hvts_ros.nodes.recorder_node:main',
            'joint_state_node = hvts_ros.nodes.joint_state_node:main',
            'hvts = hvts_ros.cli:main',
        ],
    },
)
