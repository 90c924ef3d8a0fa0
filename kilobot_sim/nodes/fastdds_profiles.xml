<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profiles for kilobot_swarm's processes (kilobot_sim/nodes/processes.py sets
     FASTRTPS_DEFAULT_PROFILES_FILE to this file unless the user set one).

     "service": rmw_fastrtps takes a service's response writer QoS from the publisher profile of
     this name. Its reliability max_blocking_time is how long a server waits, before it answers a
     request, for its response writer to match the client's response reader. The default, 100 ms,
     loses answers on a loaded machine: a client sees the server (its own endpoints matched)
     before the server has matched the client's reader, and the server then drops the answer
     ("failed to send response (timeout): client will not receive response"), so a goal or a
     lifecycle transition is never answered. Actions and lifecycle transitions are services. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <publisher profile_name="service">
      <qos>
        <reliability>
          <max_blocking_time>
            <sec>5</sec>
            <nanosec>0</nanosec>
          </max_blocking_time>
        </reliability>
      </qos>
    </publisher>
  </profiles>
</dds>
