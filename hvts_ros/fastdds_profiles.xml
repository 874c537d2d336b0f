<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the hvts_ros processes (hvts_ros/dds.py sets FASTRTPS_DEFAULT_PROFILES_FILE
     to this file unless it is set already). UDPv4 only (a killed participant's shared-memory port
     stays locked), with socket buffers of 4 MiB instead of the system's 208 KiB: a process that the
     scheduler holds back for a few tens of milliseconds (an observer, a recorder, a plant
     container at a full core) otherwise overflows its receive buffer; the datagram is lost, and a
     reliable reader then holds every later sample of that writer back until the repair, which
     comes with the writer's next heartbeat (3 s): in real time every valve of the engine stops
     actuating for that long. Linux caps the size at net.core.rmem_max / wmem_max. -->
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
