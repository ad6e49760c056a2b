# qfaap make-dataset --kind single --n 500 --out data/sim-dr --randomize-config configs/sim/randomize-cornell.yaml
# The `cornell` domain-randomisation preset, written out: the same values as `--randomize cornell`
# (tests/sim/test_randomize.py checks that they agree). Copy this file and change what you need; keys left out
# keep these values, an unknown key is an error. A pair [low, high] is drawn uniformly per scene; a *_prob is
# the share of scenes where the effect is on. Pixel values (*_px) are for a 224 px image and scale with --size.
# What each knob does: docs/simulator.md, "Domain randomisation".

# table: a plain light board (Cornell's white foam board) or a coloured, textured one
table_plain_prob: 0.6
table_plain_hue: [0.02, 0.12]          # HSV hue 0-1: warm whites
table_plain_saturation: [0.0, 0.08]
table_plain_value: [0.86, 0.98]
table_hue: [0.0, 1.0]                  # textured tables (reddish hues are kept nearly grey: not skin-like)
table_saturation: [0.0, 0.35]
table_value: [0.35, 0.95]
table_textures: [noise, stripes, wood, speckle]
table_texture_strength: [0.02, 0.15]   # largest relative change of brightness
table_texture_scale_m: [0.003, 0.03]   # feature size on the table, metres

# objects: some get a household colour (Cornell's are often dark and dull), most a texture
object_recolor_prob: 0.6
object_hue: [0.0, 1.0]
object_saturation: [0.0, 0.6]
object_value: [0.08, 0.7]
object_texture_prob: 0.7
object_textures: [noise, stripes, wood, speckle]
object_texture_strength: [0.05, 0.3]
object_texture_scale_m: [0.003, 0.02]

# light (PyBullet getCameraImage light arguments) and an image-space soft shadow
light_elevation_deg: [40.0, 90.0]      # 90 = straight above; the azimuth is uniform
light_tint: [0.0, 0.12]                # each channel of the light colour is 1 minus a draw
light_intensity: [0.9, 1.2]            # scales ambient and diffuse
light_ambient: [0.35, 0.6]
light_diffuse: [0.3, 0.5]
light_specular: [0.0, 0.15]
shadow_prob: 0.6
shadow_strength: [0.05, 0.25]           # share of light a shadowed table pixel loses
shadow_blur_px: [2.0, 6.0]

# camera, about the top-down observation view (labels are computed through the jittered camera)
camera_height_m: [-0.12, 0.02]         # along the optical axis; negative = closer to the table
camera_tilt_deg: [0.0, 8.0]            # orbit about the view centre on the table, random direction
focal_scale: [0.9, 1.1]                # fx = fy = 612 px times this

# RGB sensor (factors: 1 = unchanged)
brightness: [0.9, 1.1]
contrast: [0.9, 1.1]
saturation: [0.85, 1.15]
hue_deg: [-4.0, 4.0]
blur_px: [0.2, 1.0]                    # Gaussian sigma
rgb_noise: [1.0, 4.0]                  # Gaussian sigma, 8-bit levels

# depth sensor (structured light); holes are written as 0 (or NaN) and inpainted by the loaders
depth_noise_m: [0.0005, 0.002]
depth_edge_threshold_m: 0.01           # a jump this large between neighbours is a depth edge
depth_edge_px: [1.0, 3.0]              # width of the sensor's shadow beside a nearer surface (one side)
depth_edge_dropout: [0.3, 0.9]         # share of that shadow that drops out
depth_hole_share: [0.0, 0.02]          # share of the image in random hole blobs
depth_hole_px: [3.0, 10.0]             # blob size
depth_hole_value: zero                 # zero or nan
