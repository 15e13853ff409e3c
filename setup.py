from glob import glob
import os

from setuptools import Extension, find_packages, setup

package_name = 'rehab_traj_planner'


def config_data_files():
    """Install every file under config/ into share/<pkg>/config/, keeping subfolders."""
    by_dir = {}
    for path in sorted(glob(os.path.join('config', '**', '*'), recursive=True)):
        if os.path.isfile(path):
            dest = os.path.join('share', package_name, os.path.dirname(path))
            by_dir.setdefault(dest, []).append(path)
    return sorted(by_dir.items())


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages',
            ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ] + config_data_files(),
    # The hot loops of the fast solver, compiled: the torque cost's pass over the
    # segments, the limits' rows, the interior point's vector work and the spline's
    # segment polynomials (solvers/_torque_kernel.c, _limits_kernel.c,
    # _interior_kernel.c, _spline_kernel.c). The torque kernel's worker thread needs
    # POSIX threads (-pthread; in libc itself from glibc 2.34).
    ext_modules=[Extension(f'rehab_traj_planner.solvers.{name}',
                           [f'rehab_traj_planner/solvers/{name}.c'],
                           extra_compile_args=['-O3', '-std=c99'] + threads,
                           extra_link_args=threads)
                 for name, threads in (('_torque_kernel', ['-pthread']), ('_limits_kernel', []),
                                       ('_interior_kernel', []), ('_spline_kernel', []))],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='rehab_traj_planner developers',
    maintainer_email='dev@rehab-traj-planner.local',
    description='Patient-specific minimum-torque reaching trajectory planner '
                'for planar rehabilitation robots (ROS 2).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'planner_node = rehab_traj_planner.ros.planner_node:main',
            'mock_robot = rehab_traj_planner.ros.mock_robot_node:main',
        ],
    },
)
