"""arc6d refiner: abstract render-and-compare 6D pose refinement (library; no file formats, no CLI, no metrics).

Sub-modules, one concept each:
- ``geometry``   pose parametrisation (quaternions w,x,y,z; 4x4 object-to-camera; SVD re-orthonormalisation)
- ``gl``         owns the headless OpenGL (EGL) context
- ``mesh``       mesh container (vertices in metres, faces, UV texture, per-vertex features)
- ``render``     RGB rendering (pyrender) of textured meshes with an OpenCV pinhole camera
- ``gbuffer``    float G-buffer pass (instance id, depth, object coordinates, D-channel features)
- ``lightdr``    screen-space pose gradients (occlusion test, 1-px mask dilation, pinhole chain rule)
- ``refine``     scene-level joint pose refinement (``refine_scene``, ``RefineConfig``)
- ``loss``       the masked image residual, its box pyramid and its gradient at LightDR's pixels
- ``optim``      AdaGrad on per-object parameters (object / camera / ray-frame translation, radian / radius rotation)
- ``presets``    the named refinement settings and the default iteration count (torch-free)
- ``training_defaults`` the training hyperparameters' defaults of ``abstraction`` and its CLI (torch-free)
- ``oracle``     features rendered at the ground-truth poses: a diagnostic and test fixture, never the method
- ``abstraction`` learned dense descriptors (ResNet-34 + Light-Weight RefineNet), training, fusion onto meshes
"""
