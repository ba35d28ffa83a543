from glob import glob

from setuptools import find_packages, setup

PACKAGE = "cbc_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*")),
    ],
    package_data={PACKAGE: ["data/*"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="CBC maintainers",
    maintainer_email="maintainers@cbc-swarm.org",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "sim_node = cbc_sim.console_scripts:sim_node",
            "recorder_node = cbc_sim.console_scripts:recorder_node",
            "player_node = cbc_sim.console_scripts:player_node",
        ],
    },
)
