<?xml version="1.0"?>
<!-- Models shipped with ipm. Registered with
     parser.package_map().AddPackageXml("diagrams/models/package.xml"),
     referenced as package://ipm_models/<folder>/<file>. Nothing here downloads. -->
<package format="2">
  <name>ipm_models</name>
  <version>0.1.0</version>
  <description>Arm, table, floor and object models of the ipm project (SDFormat, primitive geometry).</description>
  <maintainer email="ipm@localhost">ipm</maintainer>
  <license>MIT</license>
</package>
