# YCB Object and Model Set: facts only (no meshes are stored in this repository).
#
# Objects: Calli et al., "The YCB Object and Model Set", ICAR 2015 / IEEE RAM 2015,
# https://www.ycbbenchmarks.com. The google_16k meshes are released under CC BY 4.0:
# attribution is required when you publish results obtained with them.
#
# Masses [kg] are the YCB object set's published mass table (as recorded in
# elpis-lab/YCB_Dataset @ b7d8884, see shared/assets/SOURCES.md). They are the real objects'
# masses, so the simulated objects have the right weight even though the scans are
# treated as uniform-density solids (the inertia is scaled to this mass).
#
# Keys (validated by ncd_bench.assets.ycb.load_manifest):
#   format       manifest format version (1)
#   set          the object set name in the cache ("ycb")
#   url_pattern  the official download of one object; {id} is replaced by the object id
#   mesh_path    where the mesh lies inside an extracted archive (the official layout)
#   scale        metres per mesh unit for every object (the google_16k scans are in metres)
#   objects      id -> {name, mass [kg], optional scale, optional notes}
format: 1
set: ycb
source: "YCB Object and Model Set (Calli et al. 2015), https://www.ycbbenchmarks.com"
license: "CC BY 4.0 (attribution required)"
url_pattern: "http://ycb-benchmarks.s3-website-us-east-1.amazonaws.com/data/google/{id}_google_16k.tgz"
mesh_path: "{id}/google_16k/textured.obj"
scale: 1.0
objects:
  002_master_chef_can: {name: master_chef_can, mass: 0.414, notes: "texture_map.png absent in the project's reference copy (over 1 MB); textured.mtl still names it"}
  003_cracker_box: {name: cracker_box, mass: 0.411}
  004_sugar_box: {name: sugar_box, mass: 0.514, notes: "texture_map.png absent in the project's reference copy (over 1 MB); textured.mtl still names it"}
  005_tomato_soup_can: {name: tomato_soup_can, mass: 0.349}
  006_mustard_bottle: {name: mustard_bottle, mass: 0.603}
  007_tuna_fish_can: {name: tuna_fish_can, mass: 0.171}
  008_pudding_box: {name: pudding_box, mass: 0.187}
  009_gelatin_box: {name: gelatin_box, mass: 0.097}
  010_potted_meat_can: {name: potted_meat_can, mass: 0.37}
  011_banana: {name: banana, mass: 0.066}
  012_strawberry: {name: strawberry, mass: 0.018}
  014_lemon: {name: lemon, mass: 0.029}
  017_orange: {name: orange, mass: 0.047}
  019_pitcher_base: {name: pitcher_base, mass: 0.178}
  021_bleach_cleanser: {name: bleach_cleanser, mass: 1.131}
  024_bowl: {name: bowl, mass: 0.147}
  025_mug: {name: mug, mass: 0.118}
  026_sponge: {name: sponge, mass: 0.0062, notes: "texture_map.png absent in the project's reference copy (over 1 MB); textured.mtl still names it"}
  036_wood_block: {name: wood_block, mass: 0.729}
  037_scissors: {name: scissors, mass: 0.082}
  040_large_marker: {name: large_marker, mass: 0.0158}
  043_phillips_screwdriver: {name: phillips_screwdriver, mass: 0.097}
  044_flat_screwdriver: {name: flat_screwdriver, mass: 0.0984}
  051_large_clamp: {name: large_clamp, mass: 0.125}
  055_baseball: {name: baseball, mass: 0.138}
  056_tennis_ball: {name: tennis_ball, mass: 0.058}
  057_racquetball: {name: racquetball, mass: 0.041}
  061_foam_brick: {name: foam_brick, mass: 0.028}
