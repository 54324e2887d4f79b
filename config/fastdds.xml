<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of every process the project starts (the Makefile's ROS
  environment and .venv/setup.bash name it in FASTRTPS_DEFAULT_PROFILES_FILE).

  Point clouds cross processes through shared memory. Fast DDS's default shared-memory segment
  is 512 KiB per process; a camera's cloud is 1.5 MB at half resolution and 5.9 MB at 640 x 576
  (16 bytes a point), so a burst of three overwrote the older clouds' fragments before they were
  read, and best-effort clouds were lost: with the default segment, bursts of three at five a
  second, 63 of 120 half-resolution and 33 of 120 full-resolution clouds arrived
  (`make bench-dds_clouds`, docs/benchmarks.md). A 32 MiB
  segment holds a full-resolution burst of three cameras with room to spare, and every cloud
  arrives (README, "On a robot"). Pages of the segment are only used as they are written; in a
  container give /dev/shm room for it (docker's shm-size option: 1 GB or more).

  UDP, for discovery and for anything shared memory cannot carry, is kept to the loopback
  interface: no DDS traffic leaves the machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST says
  the same to discovery). To reach another machine, point FASTRTPS_DEFAULT_PROFILES_FILE at a
  profile of your own.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shared_memory_32mib</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="voxafford" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shared_memory_32mib</transport_id>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
