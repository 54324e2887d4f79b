# pybullet_data's mug: a straight cylinder (radius 41 mm, height 100 mm), handle towards +y.
name: mug_pybullet
category: mug
display_name: mug
source:
  package: pybullet_data
  files:
    - path: objects/mug.obj
scale: 1.0
handle_affordances: [grasp, lift]
affordances:
  grasp:
    - box: {min: [null, 0.042, null]}
  lift: {same_as: grasp}
  pourable:                         # the top 10 % of the height, outside, lip and inside
    - box: {min: [null, null, 0.090], max: [null, 0.042, null]}
  contain:                          # the inner wall and the inner bottom, below the rim band
    - radius: {max: 0.0395}
      facing_axis: {center: [0.0, 0.0]}
      box: {max: [null, null, 0.090]}
    - radius: {max: 0.0395}
      facing: {direction: [0, 0, 1], max_angle: 45}
      box: {min: [null, null, 0.002], max: [null, null, 0.090]}
  wrap_grasp:                       # the outer wall below the rim band
    - radius: {min: 0.038}
      box: {min: [null, null, 0.004], max: [null, 0.042, 0.090]}
      except:
        - facing_axis: {center: [0.0, 0.0]}
  move:
    - same_as: [wrap_grasp, grasp]
