<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for every procan_ros process (loaded through FASTRTPS_DEFAULT_PROFILES_FILE,
     always together with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID).
     Data between processes goes over shared memory (16 MiB segments carry 853x480 rgb8 images at
     15-30 Hz without loss). UDP is on loopback only: discovery listens on 127.0.0.1, the UDP
     transport is white-listed to 127.0.0.1 (so the user-data sockets bind there too), and LOCALHOST
     mode clears multicast and makes 127.0.0.1 the only initial peer. Do not add a
     defaultUnicastLocatorList: UDP-only user locators would take data off shared memory (best-effort
     images then arrive 5-20 % of the time, measured). (rmw_fastrtps's LOCALHOST mode adds a UDPv4 transport of its
     own, whose two send sockets bind to the wildcard/interface address; with every locator on
     loopback they only ever address local peers.) -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_big</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="procan_local" is_default_profile="true">
    <rtps>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
      </builtin>
      <userTransports>
        <transport_id>shm_big</transport_id>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
