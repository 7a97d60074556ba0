cmake_minimum_required(VERSION 3.25)
project(perron VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(PERRON_BUILD_TESTS "Build the test suite" ON)
option(PERRON_BUILD_BENCH "Build the Google Benchmark executables" ON)
option(PERRON_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

list(APPEND CMAKE_PREFIX_PATH /usr/share/spectra/cmake)
include(GNUInstallDirs)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(Spectra REQUIRED)
find_package(SUNDIALS REQUIRED COMPONENTS arkode cvode ida kinsol nvecserial sunlinsolklu
             sunmatrixsparse)
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(fmt REQUIRED)
# The runtime (one process per BESS): ZeroMQ between agents, Modbus TCP to the inverter.
find_package(cppzmq REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBMODBUS REQUIRED IMPORTED_TARGET libmodbus)

if(PERRON_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=address,undefined)
endif()

# Where the CLI finds the plotting module: relative to its own executable, never at an absolute
# path baked in (see plot_script_beside in include/perron/plotting.hpp). Installed, that is
# BINDIR/<this relative path>/perron_plot.py; in the build tree, the copy made next to the CLI
# (perron_python_module below).
set(PERRON_PYTHON_INSTALL_DIR "${CMAKE_INSTALL_DATADIR}/perron/python")
file(RELATIVE_PATH PERRON_PYTHON_RELATIVE_DIR "${CMAKE_INSTALL_FULL_BINDIR}"
     "${CMAKE_INSTALL_FULL_DATADIR}/perron/python")

# PERRON_DEV_MODULES (developers only): a list of module names; when set, only src/NAME.cc and
# tests/NAME_test.cc of those modules are built (and no CLI), so that one module can be worked
# on while another is half-written.
set(PERRON_DEV_MODULES "" CACHE STRING "Build only these modules (development aid)")
if(PERRON_DEV_MODULES)
  set(PERRON_SOURCES "")
  foreach(m ${PERRON_DEV_MODULES})  # e.g. "weights" or "comm/mailbox"
    if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/src/${m}.cc)
      list(APPEND PERRON_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/src/${m}.cc)
    endif()
  endforeach()
else()
  file(GLOB_RECURSE PERRON_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cc)
endif()
# The paper's case is compiled into the library so that `perron simulate` runs it with no file.
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/examples/paper_case.toml PERRON_PAPER_CASE)
configure_file(src/paper_case.cc.in ${CMAKE_CURRENT_BINARY_DIR}/generated/paper_case.cc @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS examples/paper_case.toml)
if(NOT PERRON_DEV_MODULES)
  list(APPEND PERRON_SOURCES ${CMAKE_CURRENT_BINARY_DIR}/generated/paper_case.cc)
endif()
# Library targets follow the layers, so that a consumer links only what it uses:
#   perron::control  the per-agent law (header-only) and the message seams (src/comm/): no
#                    dependency beyond the C++ library, for an agent process
#   perron::core     graphs, readers, connectivity, Perron roots, weight design, generators:
#                    Eigen only (and fmt, OpenMP) -- no SUNDIALS, toml++ or Spectra
#   perron::sim      closed loop, stability analysis, simulator, network plant and power flow
#                    (src/network/): + SUNDIALS (ARKODE, KINSOL, KLU), Spectra
#   perron::perron   scenarios, reports, plotting bridge, pipeline benchmark: + toml++, json
#   perron::runtime  agent processes, designer, plant server: + ZeroMQ (cppzmq), libmodbus
# New files in src/ belong to perron::perron unless listed below (or under src/comm/:
# perron::control; src/network/, src/sim/, src/analysis/: perron::sim; src/runtime/:
# perron::runtime).
set(PERRON_CORE_MODULES graph graph_io connectivity perron_root weights generators atomic_file)
set(PERRON_SIM_MODULES closed_loop stability model_stability simulator)
find_package(OpenMP)
set(PERRON_CONTROL_SOURCES "")
set(PERRON_CORE_SOURCES "")
set(PERRON_SIM_SOURCES "")
set(PERRON_IO_SOURCES "")
set(PERRON_RUNTIME_SOURCES "")
if(PERRON_DEV_MODULES)
  set(PERRON_IO_SOURCES ${PERRON_SOURCES})  # one library of whatever is being worked on
else()
  foreach(f ${PERRON_SOURCES})
    get_filename_component(name ${f} NAME_WE)
    get_filename_component(dir ${f} DIRECTORY)
    if(dir MATCHES "/src/comm$")
      list(APPEND PERRON_CONTROL_SOURCES ${f})
    elseif(dir MATCHES "/src/runtime$")
      list(APPEND PERRON_RUNTIME_SOURCES ${f})
    elseif(dir MATCHES "/src/(network|sim|analysis)$")  # network plant, agent-level simulator,
                                                         # sampled-data and delay certificates
      list(APPEND PERRON_SIM_SOURCES ${f})
    elseif(name IN_LIST PERRON_CORE_MODULES)
      list(APPEND PERRON_CORE_SOURCES ${f})
    elseif(name IN_LIST PERRON_SIM_MODULES)
      list(APPEND PERRON_SIM_SOURCES ${f})
    else()
      list(APPEND PERRON_IO_SOURCES ${f})
    endif()
  endforeach()
endif()
# A component without sources (yet, or in a development build) is an INTERFACE library.
function(perron_component target sources)
  if(sources)
    add_library(${target} ${sources})
    target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic)
    set_target_properties(${target} PROPERTIES POSITION_INDEPENDENT_CODE ON)
    if(OpenMP_CXX_FOUND)
      target_link_libraries(${target} PRIVATE OpenMP::OpenMP_CXX)
    endif()
  else()
    add_library(${target} INTERFACE)
  endif()
endfunction()
perron_component(perron_control "${PERRON_CONTROL_SOURCES}")
perron_component(perron_core "${PERRON_CORE_SOURCES}")
perron_component(perron_sim "${PERRON_SIM_SOURCES}")
perron_component(perron "${PERRON_IO_SOURCES}")
perron_component(perron_runtime "${PERRON_RUNTIME_SOURCES}")
# PUBLIC for libraries with sources, INTERFACE otherwise.
function(perron_link target)
  get_target_property(type ${target} TYPE)
  if(type STREQUAL "INTERFACE_LIBRARY")
    cmake_parse_arguments(L "" "" "PUBLIC;PRIVATE" ${ARGN})
    target_link_libraries(${target} INTERFACE ${L_PUBLIC} ${L_PRIVATE})
  else()
    target_link_libraries(${target} ${ARGN})
  endif()
endfunction()
get_target_property(control_type perron_control TYPE)
if(control_type STREQUAL "INTERFACE_LIBRARY")
  target_include_directories(perron_control INTERFACE
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
else()
  target_include_directories(perron_control PUBLIC
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
endif()
perron_link(perron_core PUBLIC perron_control Eigen3::Eigen PRIVATE fmt::fmt)
perron_link(perron_sim PUBLIC perron_core
  PRIVATE Spectra::Spectra SUNDIALS::arkode SUNDIALS::cvode SUNDIALS::ida SUNDIALS::kinsol
          SUNDIALS::nvecserial SUNDIALS::sunlinsolklu SUNDIALS::sunmatrixsparse fmt::fmt)
perron_link(perron PUBLIC perron_sim
  PRIVATE tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json fmt::fmt)
target_compile_definitions(perron PRIVATE
  PERRON_PYTHON_RELATIVE_DIR="${PERRON_PYTHON_RELATIVE_DIR}")
add_library(perron::control ALIAS perron_control)
add_library(perron::core ALIAS perron_core)
add_library(perron::sim ALIAS perron_sim)
perron_link(perron_runtime PUBLIC perron
  PRIVATE cppzmq PkgConfig::LIBMODBUS fmt::fmt nlohmann_json::nlohmann_json
          tomlplusplus::tomlplusplus)
add_library(perron::perron ALIAS perron)
add_library(perron::runtime ALIAS perron_runtime)
set_target_properties(perron_control PROPERTIES EXPORT_NAME control)
set_target_properties(perron_core PROPERTIES EXPORT_NAME core)
set_target_properties(perron_sim PROPERTIES EXPORT_NAME sim)
set_target_properties(perron_runtime PROPERTIES EXPORT_NAME runtime)

if(NOT PERRON_DEV_MODULES)
file(GLOB PERRON_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/apps/*.cc)
add_executable(perron_cli ${PERRON_CLI_SOURCES})
set_target_properties(perron_cli PROPERTIES OUTPUT_NAME perron)
target_compile_options(perron_cli PRIVATE -Wall -Wextra -Wpedantic)
target_link_libraries(perron_cli PRIVATE perron perron_runtime CLI11::CLI11 fmt::fmt
  nlohmann_json::nlohmann_json)

install(TARGETS perron_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# The build tree's CLI (in this directory) finds the plotting module in ./python, copied at build
# time whenever python/perron_plot.py changes.
add_custom_command(
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/python/perron_plot.py
  COMMAND ${CMAKE_COMMAND} -E copy ${CMAKE_CURRENT_SOURCE_DIR}/python/perron_plot.py
          ${CMAKE_CURRENT_BINARY_DIR}/python/perron_plot.py
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/python/perron_plot.py
  COMMENT "Copying the plotting module into the build tree")
add_custom_target(perron_python_module ALL DEPENDS ${CMAKE_CURRENT_BINARY_DIR}/python/perron_plot.py)
add_dependencies(perron_cli perron_python_module)
endif()
# One export set per component, so that find_package(perron COMPONENTS core) loads (and finds
# the dependencies of) only what it asks for (cmake/perronConfig.cmake.in).
foreach(c control core sim perron runtime)
  set(t perron_${c})
  if(c STREQUAL "perron")
    set(t perron)
  endif()
  install(TARGETS ${t} EXPORT perron-${c}-targets
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
  install(EXPORT perron-${c}-targets NAMESPACE perron::
    DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/perron)
endforeach()
install(DIRECTORY include/perron DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(DIRECTORY python/ DESTINATION ${PERRON_PYTHON_INSTALL_DIR}
  FILES_MATCHING PATTERN "*.py" PATTERN "perron" EXCLUDE PATTERN "tests" EXCLUDE
  PATTERN "src" EXCLUDE)  # the Python package installs itself (python/CMakeLists.txt)
include(CMakePackageConfigHelpers)
configure_package_config_file(cmake/perronConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/perronConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/perron)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/perronConfigVersion.cmake
  COMPATIBILITY SameMajorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/perronConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/perronConfigVersion.cmake
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/perron)

# The Python module (issue 10): python/CMakeLists.txt, built when pybind11 is found.
option(PERRON_BUILD_PYTHON "Build the pybind11 module" ON)
if(PERRON_BUILD_TESTS)
  enable_testing()
endif()
if(PERRON_BUILD_PYTHON AND NOT PERRON_DEV_MODULES AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/python/CMakeLists.txt)
  add_subdirectory(python)
endif()
if(PERRON_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(PERRON_BUILD_BENCH AND NOT PERRON_DEV_MODULES)
  add_subdirectory(bench)
endif()
