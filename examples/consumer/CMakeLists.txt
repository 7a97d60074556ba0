# A downstream project using the installed perron package: CI builds it against `cmake --install`.
cmake_minimum_required(VERSION 3.25)
project(perron_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
find_package(perron 0.1 REQUIRED)
add_executable(consumer main.cc)
target_link_libraries(consumer PRIVATE perron::perron)
