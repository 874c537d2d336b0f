<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the hvts_ros processes (hvts_ros/dds.py sets FASTRTPS_DEFAULT_PROFILES_FILE
     to this file unless it is set already): UDPv4 instead of the built-in transports (with
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST a participant still maps Fast DDS shared-memory
     ports, /dev/shm/fastrtps_port* in /proc/<pid>/maps), and socket buffers of 4 MiB instead of
     the system's 208 KiB. With those, the sockets of a process that
     the scheduler held back for a few tens of milliseconds (a recorder, the crank) overflowed:
     736 to 878 datagrams dropped (RcvbufErrors in /proc/net/snmp) per 30 s real-time run of the
     16-valve engine, recorded; none since. A reliable sample that is lost is repaired only when a
     later one shows the gap or at the writer's heartbeat (3 s). Linux caps the size at
     net.core.rmem_max / wmem_max (4194304 on the machine measured; 212992 is a common default,
     which caps the buffers at about 416 KiB). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>hvts_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="hvts_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>hvts_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
      </rtps>
    </participant>
  </profiles>
</dds>
