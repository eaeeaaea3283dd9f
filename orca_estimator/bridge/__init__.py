"""The serial/CAN link to the RC transmitter and the sensor PCB: protocol, transports,
clock mapping and the firmware simulator. No ROS import."""
