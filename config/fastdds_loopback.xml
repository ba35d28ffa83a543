<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Loopback-only Fast DDS profile for development, tests and CI (selected by env.sh).
  Every socket binds to 127.0.0.1 and same-host traffic goes over shared memory, so
  no DDS packet leaves this machine.  Switch it off for a real multi-robot
  deployment: `CBC_DDS_LOOPBACK=0 source env.sh`.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cbc_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>cbc_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <!-- Discovery is unicast to 127.0.0.1: announce to enough participant ids for a
           whole launched swarm (sim + 6 nodes x 9 robots + tools) on one machine. -->
      <maxInitialPeersRange>100</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="cbc_loopback_participant" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>cbc_shm</transport_id>
        <transport_id>cbc_udp_loopback</transport_id>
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
