# Construction site: a large, nearly empty concrete hall. Semantic localization is expected to
# fail here ("not localized"); the world exists to test that it fails honestly.
name: construction_site
seed: 37
room: {size: [20.0, 15.0, 4.0], wall_material: concrete, floor_material: concrete}
free_area: {center: [10.0, 7.5], radii: [4.0, 3.0], height: [1.0, 2.5]}
objects:
  - {class: pallet, position: [3.0, 2.0, 0.0], yaw: 20}
  - {class: barrel, position: [17.0, 3.0, 0.0]}
  - {class: box, position: [16.0, 12.5, 0.0], yaw: 35}
  - {class: pallet, position: [4.0, 13.0, 0.0], yaw: -10}
