# A downstream project using the installed perron package: CI builds it against `cmake --install`,
# once with the full package and once with only the core component while SUNDIALS, toml++ and
# Spectra are made unfindable (-DPERRON_COMPONENT=core), which proves that core needs none of them.
cmake_minimum_required(VERSION 3.25)
project(perron_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(PERRON_COMPONENT "perron" CACHE STRING "perron component to link (core or perron)")
find_package(perron 0.1 REQUIRED COMPONENTS ${PERRON_COMPONENT})
add_executable(consumer main.cc)
target_link_libraries(consumer PRIVATE perron::${PERRON_COMPONENT})
