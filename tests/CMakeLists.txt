find_package(GTest REQUIRED)
find_package(rapidcheck REQUIRED)
include(GoogleTest)

# One executable for the whole suite keeps link time low on a 2-core machine; ctest still
# lists every test case separately through gtest_discover_tests.
if(PERRON_DEV_MODULES)
  set(PERRON_TEST_SOURCES "")
  foreach(m ${PERRON_DEV_MODULES})
    get_filename_component(base ${m} NAME)  # tests are flat: "comm/mailbox" -> mailbox_test.cc
    if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${base}_test.cc)
      list(APPEND PERRON_TEST_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/${base}_test.cc)
    endif()
  endforeach()
else()
  file(GLOB PERRON_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
endif()
add_executable(perron_tests ${PERRON_TEST_SOURCES} ${CMAKE_CURRENT_SOURCE_DIR}/test_paths.cc)
target_link_libraries(perron_tests PRIVATE perron perron_runtime cppzmq GTest::gtest_main rapidcheck fmt::fmt
  nlohmann_json::nlohmann_json Spectra::Spectra)
# The absolute paths go into test_paths.cc alone (test_paths.hpp says why); every test file sees
# its declarations (-include: a new test needs no include line to use PERRON_SOURCE_DIR).
target_include_directories(perron_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(perron_tests PRIVATE -include test_paths.hpp)
set(perron_test_cli "")
if(TARGET perron_cli)
  set(perron_test_cli "$<TARGET_FILE:perron_cli>")
  target_compile_definitions(perron_tests PRIVATE PERRON_TEST_HAVE_CLI=1)
  add_dependencies(perron_tests perron_cli)
endif()
set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/test_paths.cc PROPERTIES
  COMPILE_DEFINITIONS "PERRON_TEST_SOURCE_DIR=\"${PROJECT_SOURCE_DIR}\";PERRON_TEST_CLI=\"${perron_test_cli}\";PERRON_TEST_CMAKE=\"${CMAKE_COMMAND}\"")
gtest_discover_tests(perron_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
# The Modbus tests speak raw libmodbus to the plant server (malformed requests).
target_link_libraries(perron_tests PRIVATE PkgConfig::LIBMODBUS)

# The plotting module's own tests run under Debian's interpreter (the one with matplotlib).
find_program(PERRON_TEST_PYTHON NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH)
if(PERRON_TEST_PYTHON)
  add_test(NAME plot_module COMMAND ${PERRON_TEST_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/plot_test.py)
  set_tests_properties(plot_module PROPERTIES TIMEOUT 300)
  add_test(NAME errata_check COMMAND ${PERRON_TEST_PYTHON} ${PROJECT_SOURCE_DIR}/docs/errata_check.py)
  set_tests_properties(errata_check PROPERTIES TIMEOUT 120)
  # An independent numpy Newton power flow against `perron powerflow` (issue 7).
  if(TARGET perron_cli)
    add_test(NAME powerflow_oracle COMMAND ${PERRON_TEST_PYTHON}
             ${CMAKE_CURRENT_SOURCE_DIR}/powerflow_oracle.py $<TARGET_FILE:perron_cli>)
    set_tests_properties(powerflow_oracle PROPERTIES TIMEOUT 120)
    # perron simulate and the scipy peer agree on the paper feeder's trajectory (issue 7).
    add_test(NAME network_peer_agreement COMMAND ${PERRON_TEST_PYTHON}
             ${PROJECT_SOURCE_DIR}/bench/network_peer_check.py $<TARGET_FILE:perron_cli>)
    set_tests_properties(network_peer_agreement PROPERTIES TIMEOUT 300)
    # The over-determination of Problem 1 on a network and its remedies, asserted; perron
    # simulate's final state is the compromise it computes (issue 7).
    add_test(NAME network_overdetermination COMMAND ${PERRON_TEST_PYTHON}
             ${PROJECT_SOURCE_DIR}/bench/network_overdetermination.py --check
             --perron $<TARGET_FILE:perron_cli>)
    set_tests_properties(network_overdetermination PROPERTIES TIMEOUT 120)
    # The runtime (issue 9): agent processes over ZeroMQ on 127.0.0.1.
    foreach(t runtime_launch runtime_kill)
      add_test(NAME ${t} COMMAND ${PERRON_TEST_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/${t}_test.py
               $<TARGET_FILE:perron_cli>)
      set_tests_properties(${t} PROPERTIES TIMEOUT 240 RUN_SERIAL TRUE)
    endforeach()
    add_test(NAME runtime_launch_modbus COMMAND ${PERRON_TEST_PYTHON}
             ${CMAKE_CURRENT_SOURCE_DIR}/runtime_launch_test.py $<TARGET_FILE:perron_cli> --modbus)
    set_tests_properties(runtime_launch_modbus PROPERTIES TIMEOUT 300 RUN_SERIAL TRUE)
  endif()

endif()
