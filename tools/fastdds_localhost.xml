<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (2.14, as in ROS 2 Jazzy) profile that keeps all DDS traffic on this machine:
  only the shared-memory transport and UDPv4 restricted to the loopback interface (127.0.0.1);
  the built-in transports (UDPv4 on every interface, multicast discovery on the LAN) are disabled.
  Discovery: SHM multicast emulation between local participants, plus unicast initial peers on 127.0.0.1.
  Used via FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE (see tools/ros_env.sh).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>compander_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>compander_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="compander_localhost_only" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>compander_shm</transport_id>
          <transport_id>compander_udp_loopback</transport_id>
        </userTransports>
        <builtin>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
