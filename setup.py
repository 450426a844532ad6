from glob import glob

from setuptools import find_packages, setup

package_name = 'lhd_smpc'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config',
         sorted(glob('config/*.yaml')) + sorted(glob('config/*.csv'))),
    ],
    # The ROS 2 Python packages (rclpy, message packages) come from the ROS install or from
    # requirements.txt; they are not pip requirements of this package on a ROS machine.
    install_requires=['setuptools', 'numpy', 'scipy', 'osqp>=1.0', 'filterpy', 'matplotlib',
                      'rosbags'],
    zip_safe=True,
    maintainer='lhd_smpc maintainers',
    maintainer_email='maintainers@lhd-smpc.org',
    description='Switching MPC path tracking for articulated vehicles under slip',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'path_planner = lhd_smpc.nodes.path_planner:main',
            'tracking_error = lhd_smpc.nodes.tracking_error:main',
            'slip_estimator = lhd_smpc.nodes.slip_estimator:main',
            'switching_mpc = lhd_smpc.nodes.switching_mpc:main',
            'kinematic_sim = lhd_smpc.nodes.kinematic_sim:main',
            'bringup = lhd_smpc.nodes.bringup:main',
        ],
    },
)
