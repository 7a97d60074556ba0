# The Python module `perron` (issue 10): a package directory perron/ holding the pure-Python
# layer (python/perron/*.py: input conversion, result objects, plot) and the pybind11 extension
# perron._perron (python/src/*.cc) over the static C++ libraries.
#
#   build tree:  build/python/perron/{__init__.py, ..., _perron.cpython-*.so}, beside the
#                plotting module build/python/perron_plot.py the CLI uses:
#                PYTHONPATH=build/python /usr/bin/python3 -c 'import perron'
#   installed:   PERRON_PYTHON_SITE_DIR under the prefix (below), with a copy of perron_plot.py
#                inside the package so that perron.plot() needs nothing else.
find_package(pybind11 2.10 CONFIG QUIET)
if(NOT pybind11_FOUND)
  message(STATUS "pybind11 not found: the Python module is not built")
  return()
endif()

# Where Debian's /usr/bin/python3 looks: /usr/lib/python3/dist-packages for the prefix /usr,
# PREFIX/lib/python3.X/dist-packages otherwise (Debian puts /usr/local/lib/python3.X/
# dist-packages on sys.path; any other prefix needs PYTHONPATH set to this directory).
if(CMAKE_INSTALL_PREFIX STREQUAL "/usr")
  set(_perron_site "lib/python3/dist-packages")
else()
  set(_perron_site "lib/python${PYTHON_VERSION_MAJOR}.${PYTHON_VERSION_MINOR}/dist-packages")
endif()
set(PERRON_PYTHON_SITE_DIR "${_perron_site}" CACHE STRING
    "Install directory of the Python package perron (relative to the prefix)")

file(GLOB PERRON_PYBIND_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cc)
# NO_EXTRAS: no link-time optimisation (minutes of serial LTRANS on a shared 2-core machine for
# no measurable gain: the work is in the static libraries, compiled without LTO).
pybind11_add_module(perron_python_ext NO_EXTRAS ${PERRON_PYBIND_SOURCES})
set(_perron_pkg ${PROJECT_BINARY_DIR}/python/perron)
set_target_properties(perron_python_ext PROPERTIES
  OUTPUT_NAME _perron
  LIBRARY_OUTPUT_DIRECTORY ${_perron_pkg})
target_compile_options(perron_python_ext PRIVATE -Wall -Wextra)
target_link_libraries(perron_python_ext PRIVATE perron::perron tomlplusplus::tomlplusplus fmt::fmt)

# The pure-Python files, copied into the build tree's package whenever they change.
file(GLOB PERRON_PY_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/perron/*.py)
set(_perron_copies "")
foreach(f ${PERRON_PY_FILES})
  get_filename_component(name ${f} NAME)
  add_custom_command(OUTPUT ${_perron_pkg}/${name}
    COMMAND ${CMAKE_COMMAND} -E copy ${f} ${_perron_pkg}/${name}
    DEPENDS ${f})
  list(APPEND _perron_copies ${_perron_pkg}/${name})
endforeach()
add_custom_target(perron_python_package ALL DEPENDS ${_perron_copies})
add_dependencies(perron_python_ext perron_python_package)

install(TARGETS perron_python_ext LIBRARY DESTINATION ${PERRON_PYTHON_SITE_DIR}/perron)
install(FILES ${PERRON_PY_FILES} ${PROJECT_SOURCE_DIR}/python/perron_plot.py
        DESTINATION ${PERRON_PYTHON_SITE_DIR}/perron)

# The pytest suite, against the build tree's package and CLI, under Debian's interpreter.
if(PERRON_BUILD_TESTS AND TARGET perron_cli)
  add_test(NAME python_module
    COMMAND ${PYTHON_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests)
  set_tests_properties(python_module PROPERTIES TIMEOUT 300
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;PERRON_CLI=$<TARGET_FILE:perron_cli>;PERRON_SOURCE_DIR=${PROJECT_SOURCE_DIR};PERRON_BUILD_DIR=${PROJECT_BINARY_DIR};PERRON_CMAKE=${CMAKE_COMMAND};MPLBACKEND=Agg")
endif()
