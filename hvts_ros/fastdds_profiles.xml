<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the hvts_ros processes (hvts_ros/dds.py sets FASTRTPS_DEFAULT_PROFILES_FILE
     to this file unless it is set already): UDPv4 instead of the built-in transports, and socket
     buffers of 4 MiB instead of the system's 208 KiB. With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
     (the Makefile's and the tests' setting) rmw_fastrtps sets a participant's transports itself,
     shared memory beside UDPv4 on loopback, and the data between the processes of one host goes
     through shared memory: a 7000 rpm real-time run of the 16-valve engine received 22 UDP
     datagrams a second on the host (/proc/net/snmp) against some 3000 messages delivered, and
     benchmarks/bench_message.py (2 subscribers, 1000 messages a second for 5 s) 602-652
     datagrams for 10000 deliveries, with FASTDDS_BUILTIN_TRANSPORTS=UDPv4 or without (2026-12-25).
     The transport below then carries discovery; it carries everything with another range
     (SUBNET, ROS's default, between hosts). With those, the sockets of a process that
     the scheduler held back for a few tens of milliseconds (a recorder, the crank) overflowed:
     736 to 878 datagrams dropped (RcvbufErrors in /proc/net/snmp) per 30 s real-time run of the
     16-valve engine, recorded; none since. A reliable sample that is lost is repaired only when a
     later one shows the gap or at the writer's heartbeat (3 s). Linux caps the size at
     net.core.rmem_max / wmem_max (4194304 on the machine measured; 212992 is a common default,
     which caps the buffers at about 416 KiB).
     Every writer's heartbeat every 0.25 s instead of Fast DDS's 3 s: a reliable reader
     acknowledges (and asks for what it lost) at its writer's heartbeat, so a stopping plant
     process, which waits for its last samples to be acknowledged (nodes.common.wait_acked),
     waited up to 3 s per publisher, and a lost sample waited 3 s for its repair. What the heartbeats cost, on the idle 16-valve engine
     (hvts bench in real time, 6 cycles at a real-time factor of 0.01, two runs each; an XML
     comment holds no double hyphen): 0.061 and
     0.088 cores in all processes with 3 s, 0.079 and 0.088 with 0.25 s, 0.078 and 0.086 with
     0.1 s: within the runs' spread.
     Every participant announces itself every second instead of every 3 s (leaseAnnouncement): a
     process that starts while the others run (an ECU in the place of a killed one) is found at
     one of their announcements, 2.4 s after it subscribed in three of four tries with 3 s, 0.6 to
     1.0 s with 1 s, for 283 datagrams a second sent on the host against 100 (docs/reliability.md,
     "A dead or silent ECU"). -->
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
        <builtin>
          <discovery_config>
            <leaseAnnouncement><sec>1</sec><nanosec>0</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
      </rtps>
    </participant>
    <data_writer profile_name="hvts_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>250000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
