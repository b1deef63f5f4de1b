# Any mesh file: ngdata ... object=mesh object.name_or_path=PATH object.unit=mm
defaults:
  - schema
  - _self_

name_or_path: ???
unit: m
