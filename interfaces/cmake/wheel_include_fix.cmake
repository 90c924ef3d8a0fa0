# The message packages of the PyPI ROS wheel set (ros-python-wheels) export CMake targets whose
# INTERFACE_INCLUDE_DIRECTORIES name folders of the machine that built the wheels (its Python and
# NumPy headers). No user machine has them, and the generate step stops on the first one.
# kilobot_drop_missing_includes() removes, from every imported target of the project, each
# include folder that does not exist here. It runs deferred, at the end of configure, so it sees
# the targets that rosidl_generate_interfaces() imported; no installed file is edited.

function(_kilobot_drop_missing_includes_in dir)
  get_property(subdirs DIRECTORY "${dir}" PROPERTY SUBDIRECTORIES)
  foreach(sub IN LISTS subdirs)
    _kilobot_drop_missing_includes_in("${sub}")
  endforeach()
  get_property(targets DIRECTORY "${dir}" PROPERTY IMPORTED_TARGETS)
  foreach(target IN LISTS targets)
    get_target_property(includes ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT includes)
      continue()
    endif()
    set(existing "")
    foreach(include IN LISTS includes)
      # generator expressions are resolved later: keep them
      if(include MATCHES "^\\$<" OR EXISTS "${include}")
        list(APPEND existing "${include}")
      endif()
    endforeach()
    set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${existing}")
  endforeach()
endfunction()

macro(kilobot_drop_missing_includes)
  cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}"
    CALL _kilobot_drop_missing_includes_in "${CMAKE_SOURCE_DIR}")
endmacro()
