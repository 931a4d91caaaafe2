"""The one part of the build that pyproject.toml cannot state (outside setuptools' experimental
ext-modules table): the vehicle's 400 Hz loop, compiled (sitl/_kernel.c).

It must give the same doubles as the Python it transcribes, so: no fused multiply-adds, no
fast math, and the C library's own sin, cos, tan, pow and atan2 (as Python's math calls them)
rather than the compiler's. Optional: where there is no C compiler the install goes on and
the vehicle runs the Python (sitl.vehicle).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "sitl._kernel",
            sources=["sitl/_kernel.c"],
            extra_compile_args=[
                "-O2",
                "-ffp-contract=off",
                "-fno-fast-math",
                "-fno-builtin-sin",
                "-fno-builtin-cos",
                "-fno-builtin-sincos",
                "-fno-builtin-pow",
                "-fno-builtin-atan2",
                "-fno-builtin-tan",
            ],
            optional=True,
        )
    ]
)
