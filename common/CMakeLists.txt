# common/: the lowest layer (docs/architecture.md), shared by every other folder.
include(${CMAKE_CURRENT_SOURCE_DIR}/settings.cmake)
